// vlat/sim/observation.hpp -- what a policy sees and what it sends: the observation of one control
// step and LIBERO's 7-D end-effector delta action. Small on purpose: a policy names these types
// without paying for the world, the renderer or the evaluation harness (sim/eval.hpp fills
// observations; sim/control.hpp executes actions).
#pragma once

#include <array>
#include <string>

#include "vlat/sim/image.hpp"

namespace vlat::sim {

class world;
struct episode;

using action = std::array<float, 7>;  // [dx dy dz drx dry drz gripper], LIBERO convention (sim/control.hpp)

struct observation {
    rgb_image agentview, wrist;            // H x W x 3, row 0 = top (empty when rendering is off)
    std::array<float, 8> proprio{};        // OpenVLA-OFT LIBERO state
    std::string language;
    int step = 0;
    const world* state = nullptr;          // privileged state, for scripted and replay baselines only
    const episode* ep = nullptr;           // the episode being run (task after perturbation)
};

}  // namespace vlat::sim
