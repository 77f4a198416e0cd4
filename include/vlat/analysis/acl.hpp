// vlat/analysis/acl.hpp -- ACL (action-consistent language) labels of an action chunk, the
// diagnostic phases of a demonstration, and the language / action / alignment accuracies.
//
// A chunk is C rows of LIBERO's 7-D end-effector delta action [dx dy dz | rx ry rz | gripper]
// in its own units (the de-normalized actions; gripper > 0 closes). Labels (all from one chunk):
//   direction    v = mean over the C rows of (dx, dy, dz); masked (-1) when ||v||_2 < tau_dir;
//                else the dominant axis j* = argmax |v_j| and its sign -> one of the six
//                direction words of sim::vocab (world frame: front +x, back -x, left +y,
//                right -y, up +z, down -z), index 2 j* + (v_j* < 0) into vocab::direction_words
//   orientation  the same rule on the mean rotation (rx, ry, rz) with tau_rot: the word of the
//                dominant rotation axis and its sign (e.g. "up" = about +z)
//   grasp        the last row's gripper command: 0 "yes" (closed, > 0), 1 "no" (open)
//   completion   0 "yes" (the chunk's second half is still: mean translation below tau_dir), 1 "no"
// Phases of a demonstration step t of an n-step episode (exclusive, first match wins):
//   completion   t >= n - 2 C (near-terminal states)
//   grasp        the demonstrated gripper command changes sign within [t, t + C)
//   orientation  the demonstrated chunk's orientation label is defined
//   direction    t < 0.6 n and the direction label is defined (early translational motion)
// Diagnostic metrics per phase: language accuracy (the language channel's word = the
// demonstrated chunk's label), action accuracy (the label of the policy's predicted chunk = the
// demonstrated label), alignment accuracy (language word = the predicted chunk's label,
// regardless of correctness).
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string_view>

#include "vlat/core/assert.hpp"
#include "vlat/sim/language.hpp"

namespace vlat::analysis {

struct acl_options {
    double tau_dir = 0.1;  // minimum ||mean translation|| (action units: 1 = 5 cm per step)
    double tau_rot = 0.1;  // minimum ||mean rotation|| (action units: 1 = 0.5 rad per step)
};

enum class acl_phase : std::uint8_t { completion, direction, grasp, orientation };
inline constexpr std::size_t n_acl_phases = 4;
inline constexpr std::array<acl_phase, n_acl_phases> all_acl_phases{acl_phase::completion, acl_phase::direction, acl_phase::grasp,
                                                                    acl_phase::orientation};
inline std::string_view acl_phase_name(acl_phase p) {
    switch (p) {
        case acl_phase::completion: return "task completion";
        case acl_phase::direction: return "direction";
        case acl_phase::grasp: return "grasp";
        case acl_phase::orientation: return "orientation";
    }
    return "?";
}

inline constexpr std::array<std::string_view, 2> yes_no_words{"yes", "no"};
// The label words of a phase, indexed by the label.
inline std::span<const std::string_view> acl_words(acl_phase p) {
    if (p == acl_phase::direction || p == acl_phase::orientation) return sim::vocab::direction_words;
    return yes_no_words;
}

namespace detail {
// Word index of the dominant axis of m (the vocabulary's rule with no dominance margin), -1 when
// ||m|| < tau.
inline int dominant_direction(const sim::vec3& m, double tau) {
    if (m.norm() < tau) return -1;
    const std::string_view w = sim::vocab::direction_word(m, false, 0.0, 1.0);
    for (std::size_t i = 0; i < sim::vocab::direction_words.size(); ++i)
        if (sim::vocab::direction_words[i] == w) return int(i);
    return -1;
}
inline sim::vec3 mean_of(std::span<const float> chunk, std::size_t A, std::size_t first_col, std::size_t row0, std::size_t row1) {
    sim::vec3 m = sim::vec3::Zero();
    for (std::size_t r = row0; r < row1; ++r)
        for (int k = 0; k < 3; ++k) m[k] += chunk[r * A + first_col + std::size_t(k)];
    return row1 > row0 ? sim::vec3(m / double(row1 - row0)) : m;
}
inline void check_chunk(std::span<const float> chunk, std::size_t A, const char* who) {
    VLAT_CHECK(A >= 7 && chunk.size() >= A && chunk.size() % A == 0,
               who << ": a chunk of " << chunk.size() << " values with action dim " << A << " (need C x 7 LIBERO actions)");
}
}  // namespace detail

// chunk: (C, A) row-major. Index into vocab::direction_words, or -1 (stationary).
inline int acl_direction(std::span<const float> chunk, std::size_t A = 7, const acl_options& o = {}) {
    detail::check_chunk(chunk, A, "acl_direction");
    return detail::dominant_direction(detail::mean_of(chunk, A, 0, 0, chunk.size() / A), o.tau_dir);
}
inline int acl_orientation(std::span<const float> chunk, std::size_t A = 7, const acl_options& o = {}) {
    detail::check_chunk(chunk, A, "acl_orientation");
    return detail::dominant_direction(detail::mean_of(chunk, A, 3, 0, chunk.size() / A), o.tau_rot);
}
inline int acl_grasp(std::span<const float> chunk, std::size_t A = 7) {
    detail::check_chunk(chunk, A, "acl_grasp");
    return chunk[chunk.size() - A + 6] > 0.f ? 0 : 1;
}
inline int acl_completion(std::span<const float> chunk, std::size_t A = 7, const acl_options& o = {}) {
    detail::check_chunk(chunk, A, "acl_completion");
    const std::size_t C = chunk.size() / A;
    return detail::mean_of(chunk, A, 0, C / 2, C).norm() < o.tau_dir ? 0 : 1;
}
inline int acl_label(acl_phase p, std::span<const float> chunk, std::size_t A = 7, const acl_options& o = {}) {
    switch (p) {
        case acl_phase::completion: return acl_completion(chunk, A, o);
        case acl_phase::direction: return acl_direction(chunk, A, o);
        case acl_phase::grasp: return acl_grasp(chunk, A);
        case acl_phase::orientation: return acl_orientation(chunk, A, o);
    }
    return -1;
}

// Phase of step t of an n-step demonstration whose chunk from t is `chunk` (C, A), and whose
// gripper commands over [t, t + C) are `gripper` (fewer past the end); -1 = no phase.
inline int acl_phase_of(std::size_t t, std::size_t n, std::span<const float> chunk, std::span<const float> gripper,
                        std::size_t A = 7, const acl_options& o = {}) {
    detail::check_chunk(chunk, A, "acl_phase_of");
    const std::size_t C = chunk.size() / A;
    if (t + 2 * C >= n) return int(acl_phase::completion);
    for (std::size_t i = 1; i < gripper.size(); ++i)
        if ((gripper[i] > 0.f) != (gripper[0] > 0.f)) return int(acl_phase::grasp);
    if (acl_orientation(chunk, A, o) >= 0) return int(acl_phase::orientation);
    if (double(t) < 0.6 * double(n) && acl_direction(chunk, A, o) >= 0) return int(acl_phase::direction);
    return -1;
}

// Counts of the diagnostic, one per phase.
struct acl_counts {
    std::array<std::size_t, n_acl_phases> n{}, language{}, action{}, aligned{};
    // truth: the demonstrated label; language: the language channel's word index; action: the
    // label of the predicted chunk (-1 = undefined, counted as a miss).
    void add(acl_phase p, int truth, int language_word, int action_label) {
        const auto k = std::size_t(p);
        ++n[k];
        language[k] += language_word == truth;
        action[k] += action_label == truth;
        aligned[k] += language_word == action_label;
    }
    static double rate(std::size_t hit, std::size_t total) { return total ? double(hit) / double(total) : 0.0; }
};

}  // namespace vlat::analysis
