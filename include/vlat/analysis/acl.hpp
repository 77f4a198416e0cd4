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
// The question of each phase (acl_question), posed in the text slot in place of the instruction
// on the same observation and answered at its own last valid text token through the LM head (the
// VQA convention of recipes/vqa.hpp), the answer being the phase's most likely label word:
//   direction    "which way is the gripper to move"   -> one of the six direction words
//   grasp        "is the gripper closed next"         -> yes / no
//   completion   "task done <goal phrase>"            -> yes / no (the VQA task_done template,
//                                                        sim::vocab::q_task_done)
//   orientation  "which way is the gripper to turn"   -> one of the six direction words
// (every word is in the world vocabulary, sim::world_corpus).
// Diagnostic metrics per phase: language accuracy (the language channel's word = the
// demonstrated chunk's label), action accuracy (the label of the policy's predicted chunk = the
// demonstrated label), alignment accuracy (language word = the predicted chunk's label,
// regardless of correctness). Chance per phase (acl_counts::chance) is the accuracy of the best
// constant answer: the largest share one label has among the phase's demonstrated labels. A
// language channel that gave one word to every sample of a phase (acl_counts::constant_language)
// is at chance by construction, whatever its accuracy reads.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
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

// The phase's question; goal_phrase is sim::vocab::goal_phrase of the episode's world (used by
// the completion question only).
inline std::string acl_question(acl_phase p, std::string_view goal_phrase = {}) {
    switch (p) {
        case acl_phase::completion: return sim::vocab::q_task_done(goal_phrase);
        case acl_phase::direction: return "which way is the gripper to move";
        case acl_phase::grasp: return "is the gripper closed next";
        case acl_phase::orientation: return "which way is the gripper to turn";
    }
    return {};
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
    static constexpr std::size_t max_words = 6;  // the largest label set (the direction words)
    std::array<std::size_t, n_acl_phases> n{}, language{}, action{}, aligned{};
    // Per phase and label word: how often it was the demonstrated label / the language answer.
    std::array<std::array<std::size_t, max_words>, n_acl_phases> truth_words{}, language_words{};
    // truth: the demonstrated label; language: the language channel's word index; action: the
    // label of the predicted chunk (-1 = undefined, counted as a miss).
    void add(acl_phase p, int truth, int language_word, int action_label) {
        const auto k = std::size_t(p);
        const auto words = acl_words(p).size();
        VLAT_CHECK(truth >= 0 && std::size_t(truth) < words, "acl_counts::add: the demonstrated label " << truth << " of phase '"
                                                                << acl_phase_name(p) << "' is not one of its " << words << " words");
        VLAT_CHECK(language_word >= -1 && language_word < int(words),
                   "acl_counts::add: language answer " << language_word << " of phase '" << acl_phase_name(p) << "' (" << words << " words)");
        ++n[k];
        language[k] += language_word == truth;
        action[k] += action_label == truth;
        aligned[k] += language_word == action_label;
        ++truth_words[k][std::size_t(truth)];
        if (language_word >= 0) ++language_words[k][std::size_t(language_word)];
    }
    // Adds every count of o (pooling runs).
    void merge(const acl_counts& o) {
        for (std::size_t k = 0; k < n_acl_phases; ++k) {
            n[k] += o.n[k];
            language[k] += o.language[k];
            action[k] += o.action[k];
            aligned[k] += o.aligned[k];
            for (std::size_t w = 0; w < max_words; ++w) {
                truth_words[k][w] += o.truth_words[k][w];
                language_words[k][w] += o.language_words[k][w];
            }
        }
    }
    static double rate(std::size_t hit, std::size_t total) { return total ? double(hit) / double(total) : 0.0; }
    // Accuracy of the best constant answer in phase p (0 without samples).
    double chance(acl_phase p) const {
        const auto& t = truth_words[std::size_t(p)];
        return rate(*std::max_element(t.begin(), t.end()), n[std::size_t(p)]);
    }
    // How many different words the language channel answered in phase p.
    std::size_t distinct_answers(acl_phase p) const {
        std::size_t k = 0;
        for (auto c : language_words[std::size_t(p)]) k += c > 0;
        return k;
    }
    // The language channel's most frequent answer in phase p (-1 without answers).
    int modal_answer(acl_phase p) const {
        const auto& a = language_words[std::size_t(p)];
        const auto it = std::max_element(a.begin(), a.end());
        return *it ? int(it - a.begin()) : -1;
    }
    // One word for every sample of phase p: the language channel is at chance.
    bool constant_language(acl_phase p) const { return n[std::size_t(p)] > 0 && distinct_answers(p) <= 1; }
};

}  // namespace vlat::analysis
