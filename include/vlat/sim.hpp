// vlat/sim.hpp -- the bundled kinematic tabletop world (arm kinematics, LIBERO-style actions,
// world rules and predicates, suites, experts, datasets, perturbations, cameras and evaluation).
#pragma once

#include "vlat/sim/arm.hpp"
#include "vlat/sim/control.hpp"
#include "vlat/sim/dataset.hpp"
#include "vlat/sim/eval.hpp"
#include "vlat/sim/expert.hpp"
#include "vlat/sim/image.hpp"
#include "vlat/sim/language.hpp"
#include "vlat/sim/observation.hpp"
#include "vlat/sim/observe.hpp"
#include "vlat/sim/perturb.hpp"
#include "vlat/sim/png.hpp"
#include "vlat/sim/render.hpp"
#include "vlat/sim/tasks.hpp"
#include "vlat/sim/world.hpp"
