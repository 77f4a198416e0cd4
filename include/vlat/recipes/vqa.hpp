// vlat/recipes/vqa.hpp -- visual question answering about tabletop scenes: data, training, scores.
//
// Questions (templates and direction frame in sim/language.hpp) are generated from the world
// state, and every answer is ONE word of the vocabulary:
//   colour       colour name of a visible object or fixture (nearest reference colour of its RGB)
//   relation     dominant planar direction of a's centre from b's (|d| >= 4 cm and >= 1.5x the
//                other axis): left / right / front / back
//   relation_yn  the same relation asked about one direction word: yes / no
//   object_at    the one object resting directly on / in a receptacle (or "nothing"), or the
//                object nearest to a body (the runner-up at least 3 cm farther)
//   drawer_open  yes when q < -0.14 (the Open predicate), no when q > -0.005 (Close); else not asked
//   gripper_dir  dominant 3-D direction of an object's centre from the TCP (same thresholds): one
//                of the six direction words
//   task_done    whether the scene's goal holds (world::goal_holds)
// Bodies resting (transitively) in a drawer that is not open (q > -0.10) are hidden and not asked
// about, nor is an object the gripper holds.
//
// Scenes (make_vqa_set): for every task of the chosen suites and every init state id in
// [init_begin, init_begin + init_count): the init state, rendered as is or, with probability
// scene_shuffle, with each cabinet drawer independently open or shut and the arm moved to
// q_home + r u (r ~ U[0.1, 0.5] rad, u uniform on S^6, redrawn below table + 5 cm); then the
// scripted expert (demonstration noise, sim/expert.hpp) runs the task to completion, and
// mid_states states at uniformly drawn steps of the rollout plus its final state are added. Each
// scene is rendered by the observer (agentview + wrist, visual defaults). Held-out sets use other
// init ids (the evaluation ids 0..49 against the demonstration pool 50..99).
//
// Balance: each scene asks up to questions_per_scene questions of different types, the
// least-asked types first. Within a type the candidate whose answer has been given least often
// is asked, and never an answer that already makes up more than half of that type's questions,
// so a constant answer scores at most ~50% on any type (vqa_majority reports the exact share).
//
// A sample = scene (images, proprio), question ids in the fixed text slot (presets.hpp rule; every
// question fits), the answer id, the type. Everything is deterministic from vqa_options::seed.
//
// Training (train_vqa): the backbone reads the question in its text slot; the answer is read at
// the LAST VALID TEXT TOKEN through the LM head (logits over the whole vocabulary), cross-entropy,
// backward through lm_backward and backbone::backward; AdamW with warmup + cosine, gradient
// clipping, minibatches drawn with replacement. vqa_accuracy: argmax over the vocabulary, batched.
// Proprio enters raw (world metres, radians), as world::proprio() returns it.
#pragma once

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <functional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/policies/backbone.hpp"
#include "vlat/policies/presets.hpp"
#include "vlat/policies/tokenizer.hpp"
#include "vlat/sim/language.hpp"
#include "vlat/sim/expert.hpp"
#include "vlat/sim/image.hpp"
#include "vlat/sim/observe.hpp"
#include "vlat/sim/tasks.hpp"
#include "vlat/sim/world.hpp"
#include "vlat/train/losses.hpp"
#include "vlat/train/optim.hpp"
#include "vlat/train/schedule.hpp"

namespace vlat::recipes {

using policies::backbone;
using policies::encode_text_slot;
using policies::tiny_vlm_config;
using policies::word_tokenizer;


enum class vqa_type : std::uint8_t { colour, relation, relation_yn, object_at, drawer_open, gripper_dir, task_done };
inline constexpr std::size_t n_vqa_types = 7;
inline constexpr std::array<vqa_type, n_vqa_types> all_vqa_types{vqa_type::colour,      vqa_type::relation,    vqa_type::relation_yn,
                                                                 vqa_type::object_at,   vqa_type::drawer_open, vqa_type::gripper_dir,
                                                                 vqa_type::task_done};
inline std::string_view vqa_type_name(vqa_type t) {
    switch (t) {
        case vqa_type::colour: return "colour";
        case vqa_type::relation: return "relation";
        case vqa_type::relation_yn: return "relation_yn";
        case vqa_type::object_at: return "object_at";
        case vqa_type::drawer_open: return "drawer_open";
        case vqa_type::gripper_dir: return "gripper_dir";
        case vqa_type::task_done: return "task_done";
    }
    return "?";
}

struct vqa_question {
    vqa_type type;
    std::string question;
    std::string answer;  // one word
};

// ---- ground truth -----------------------------------------------------------------------------

// Is body i out of sight: resting (transitively) in a drawer that is not open?
inline bool vqa_hidden(const sim::world& w, int i) {
    for (int k = 0, s = w[i].support; s >= 0 && k < 16; ++k, s = w[s].support)
        if (w[s].kind == sim::body_kind::drawer && w[s].q > -0.10) return true;
    return false;
}

// Every question the world state answers, with its answer (types in all_vqa_types order).
inline std::vector<vqa_question> vqa_questions(const sim::world& w) {
    namespace vc = sim::vocab;
    std::vector<vqa_question> out;
    const int n = static_cast<int>(w.bodies().size());
    auto askable = [&](int i) { return vc::nameable(w[i]) && !vqa_hidden(w, i) && i != w.held(); };
    std::vector<std::string> ref(static_cast<std::size_t>(n));
    for (int i = 0; i < n; ++i) ref[static_cast<std::size_t>(i)] = vc::refer(w, i);
    auto R = [&](int i) -> const std::string& { return ref[static_cast<std::size_t>(i)]; };

    for (int i = 0; i < n; ++i)
        if (askable(i)) out.push_back({vqa_type::colour, vc::q_colour(R(i)), std::string(vc::colour_name(w[i].rgb))});

    for (int i = 0; i < n; ++i) {
        if (!askable(i)) continue;
        for (int j = 0; j < n; ++j) {
            if (j == i || !askable(j) || w[i].noun == w[j].noun) continue;
            const std::string_view d = vc::direction_word(w[i].pos - w[j].pos, true);
            if (d.empty()) continue;
            out.push_back({vqa_type::relation, vc::q_relation(R(i), R(j)), std::string(d)});
            for (std::size_t k = 0; k < 4; ++k)
                out.push_back({vqa_type::relation_yn, vc::q_relation_yn(R(i), vc::direction_words[k], R(j)),
                               vc::direction_words[k] == d ? "yes" : "no"});
        }
    }

    for (int r = 0; r < n; ++r) {
        const sim::body& rb = w[r];
        const bool drawer = rb.kind == sim::body_kind::drawer;
        if (drawer ? rb.q > -0.14 : !(askable(r) && (rb.container || rb.wide_top))) continue;
        std::string ans;
        bool ok = true;
        for (int j = 0; j < n && ok; ++j) {
            if (w[j].support != r || w[j].kind != sim::body_kind::object || j == w.held()) continue;
            const std::string a = vc::answer_word(w[j].noun);
            if (ans.empty()) ans = a;
            else if (ans != a) ok = false;  // two different objects: not a one-word answer
        }
        if (ok) out.push_back({vqa_type::object_at, vc::q_on(R(r), rb.container), ans.empty() ? std::string(vc::nothing_word) : ans});
    }
    for (int b = 0; b < n; ++b) {
        if (!askable(b)) continue;
        double d1 = 1e9, d2 = 1e9;
        int best = -1;
        for (int j = 0; j < n; ++j) {
            if (j == b || !askable(j) || w[j].kind != sim::body_kind::object || w[j].support == b || w[b].support == j) continue;
            const double d = (w[j].xy() - w[b].xy()).norm();
            if (d < d1) {
                d2 = d1;
                d1 = d;
                best = j;
            } else if (d < d2) {
                d2 = d;
            }
        }
        if (best >= 0 && d2 >= d1 + 0.03) out.push_back({vqa_type::object_at, vc::q_nearest(R(b)), vc::answer_word(w[best].noun)});
    }

    for (int i = 0; i < n; ++i) {
        const sim::body& d = w[i];
        if (d.kind != sim::body_kind::drawer) continue;
        if (d.q < -0.14) out.push_back({vqa_type::drawer_open, vc::q_drawer_open(R(i)), "yes"});
        else if (d.q > -0.005) out.push_back({vqa_type::drawer_open, vc::q_drawer_open(R(i)), "no"});
    }

    const sim::vec3 tcp = w.tcp().translation();
    for (int i = 0; i < n; ++i) {
        if (!askable(i) || w[i].kind != sim::body_kind::object) continue;
        const std::string_view d = vc::direction_word(w[i].pos - tcp, false);
        if (!d.empty()) out.push_back({vqa_type::gripper_dir, vc::q_gripper_dir(R(i)), std::string(d)});
    }

    if (!w.goal().empty()) out.push_back({vqa_type::task_done, vc::q_task_done(vc::goal_phrase(w)), w.goal_holds() ? "yes" : "no"});
    return out;
}

// ---- data set ---------------------------------------------------------------------------------

enum class vqa_stage : std::uint8_t { init, mid, end };

struct vqa_scene {
    sim::rgb_image agentview, wrist;   // H x W x 3 each
    std::array<float, 8> proprio{};    // world::proprio()
    sim::suite suite = sim::suite::spatial;
    int task = 0, init_id = 0, step = 0;
    vqa_stage stage = vqa_stage::init;
};

struct vqa_sample {
    std::uint32_t scene = 0;
    vqa_type type = vqa_type::colour;
    std::string question, answer;
    std::vector<std::int32_t> ids;     // (L) text slot
    std::vector<std::uint8_t> valid;   // (L)
    std::uint32_t words = 0;           // the answer is read at slot position words - 1
    std::int32_t answer_id = 0;
};

struct vqa_set {
    std::size_t text_tokens = 0;
    std::vector<vqa_scene> scenes;
    std::vector<vqa_sample> samples;
    std::array<std::size_t, n_vqa_types> count() const {
        std::array<std::size_t, n_vqa_types> c{};
        for (const auto& s : samples) ++c[static_cast<std::size_t>(s.type)];
        return c;
    }
};

struct vqa_options {
    std::vector<sim::suite> suites{sim::all_suites.begin(), sim::all_suites.end()};
    int init_begin = sim::demo_pool_begin;  // init ids [init_begin, init_begin + init_count)
    int init_count = 4;
    int mid_states = 3;                     // rollout states per episode, besides the final one
    double scene_shuffle = 0.5;             // probability of the drawer / arm shuffle of an init scene
    std::size_t questions_per_scene = 4;
    std::size_t text_tokens = tiny_vlm_config::text_tokens;
    std::uint64_t seed = 0;
};

namespace detail {

inline void shuffle_scene(sim::world& w, vlat::rng& r) {
    for (int i = 0; i < static_cast<int>(w.bodies().size()); ++i)
        if (w[i].kind == sim::body_kind::drawer) w.set_joint(i, r.bernoulli(0.5) ? w[i].q_lo : w[i].q_hi);
    const sim::panda_model& m = w.model();
    for (int attempt = 0; attempt < 100; ++attempt) {
        sim::panda_model::vecq u;
        for (int k = 0; k < 7; ++k) u[k] = r.normal_d();
        const sim::panda_model::vecq q = m.q_home + (0.1 + 0.4 * r.uniform_d()) * u.normalized();
        if ((q.array() < m.q_min.array()).any() || (q.array() > m.q_max.array()).any()) continue;
        w.reset_arm(q);
        if (w.tcp().translation().z() >= w.config().table_z + 0.05) return;
    }
    w.reset_arm(m.q_home);
}

// Greedy answer balance (see the file header).
struct vqa_balancer {
    std::array<std::vector<std::pair<std::string, std::size_t>>, n_vqa_types> counts;
    std::array<std::size_t, n_vqa_types> total{};
    std::size_t& count(vqa_type t, const std::string& a) {
        auto& v = counts[static_cast<std::size_t>(t)];
        for (auto& [k, c] : v)
            if (k == a) return c;
        v.emplace_back(a, 0);
        return v.back().second;
    }
    // Index into cands of the question to ask for type t, or -1.
    int pick(vqa_type t, const std::vector<const vqa_question*>& cands, vlat::rng& r) {
        int best = -1;
        std::size_t best_c = 0, ties = 0;
        const std::size_t n = total[static_cast<std::size_t>(t)];
        for (std::size_t i = 0; i < cands.size(); ++i) {
            const std::size_t c = count(t, cands[i]->answer);
            if (2 * c > n) continue;  // already more than half of this type
            if (best < 0 || c < best_c) {
                best = static_cast<int>(i);
                best_c = c;
                ties = 1;
            } else if (c == best_c && r.below(++ties) == 0) {
                best = static_cast<int>(i);  // uniform among the least-used
            }
        }
        return best;
    }
    void add(vqa_type t, const std::string& a) {
        ++count(t, a);
        ++total[static_cast<std::size_t>(t)];
    }
};

}  // namespace detail

// Builds a VQA set (see the file header). Throws if a question does not fit the text slot or an
// answer is not a vocabulary word.
inline vqa_set make_vqa_set(const word_tokenizer& tok, const vqa_options& opt) {
    VLAT_CHECK(opt.text_tokens > 0 && opt.init_count > 0 && opt.mid_states >= 0, "make_vqa_set: text_tokens " << opt.text_tokens
                                                                                     << ", init_count " << opt.init_count
                                                                                     << ", mid_states " << opt.mid_states);
    vqa_set set;
    set.text_tokens = opt.text_tokens;
    detail::vqa_balancer bal;
    sim::observer obs;
    const sim::visual_settings vs{};
    sim::world w;
    std::vector<sim::world> states;

    auto add_scene = [&](const sim::world& s, const sim::task_def& t, int init_id, vqa_stage stage, vlat::rng& r) {
        vqa_scene sc;
        obs.render(s, vs, sc.agentview, sc.wrist);
        sc.proprio = s.proprio();
        sc.suite = t.s;
        sc.task = t.index;
        sc.init_id = init_id;
        sc.step = s.steps();
        sc.stage = stage;
        const auto scene_index = static_cast<std::uint32_t>(set.scenes.size());
        set.scenes.push_back(std::move(sc));

        const std::vector<vqa_question> qs = vqa_questions(s);
        std::array<std::vector<const vqa_question*>, n_vqa_types> by_type;
        for (const auto& q : qs) by_type[static_cast<std::size_t>(q.type)].push_back(&q);
        // Least-asked types first, ties in a random order.
        std::array<std::size_t, n_vqa_types> order{};
        std::array<std::uint64_t, n_vqa_types> tie{};
        for (std::size_t k = 0; k < n_vqa_types; ++k) {
            order[k] = k;
            tie[k] = r.next();
        }
        std::sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
            return bal.total[a] != bal.total[b] ? bal.total[a] < bal.total[b] : tie[a] < tie[b];
        });
        std::size_t asked = 0;
        for (std::size_t k : order) {
            if (asked == opt.questions_per_scene) break;
            const vqa_type ty = all_vqa_types[k];
            const int pick = bal.pick(ty, by_type[k], r);
            if (pick < 0) continue;
            const vqa_question& q = *by_type[k][static_cast<std::size_t>(pick)];
            vqa_sample smp;
            smp.scene = scene_index;
            smp.type = ty;
            smp.question = q.question;
            smp.answer = q.answer;
            smp.ids.resize(opt.text_tokens);
            smp.valid.resize(opt.text_tokens);
            std::size_t dropped = 0;
            smp.words = static_cast<std::uint32_t>(encode_text_slot(tok, q.question, smp.ids, smp.valid, &dropped));
            VLAT_CHECK(dropped == 0 && smp.words > 0, "make_vqa_set: question \"" << q.question << "\" has "
                                                          << word_tokenizer::split(q.question).size() << " words, the text slot holds "
                                                          << opt.text_tokens);
            smp.answer_id = tok.id(q.answer, true);
            bal.add(ty, q.answer);
            set.samples.push_back(std::move(smp));
            ++asked;
        }
    };

    for (sim::suite s : opt.suites)
        for (int k = 0; k < sim::tasks_per_suite; ++k) {
            const sim::task_def& t = sim::get_task(s, k);
            for (int id = opt.init_begin; id < opt.init_begin + opt.init_count; ++id) {
                vlat::rng r(opt.seed ^ sim::init_seed(s, k, id, 0x5641));
                sim::make_init_state(w, t, id);
                {
                    sim::world w0 = w;
                    if (r.bernoulli(opt.scene_shuffle)) detail::shuffle_scene(w0, r);
                    add_scene(w0, t, id, vqa_stage::init, r);
                }
                sim::scripted_expert ex(t, w, sim::expert_options::demo(r.next()));
                states.clear();
                const int max_steps = sim::suite_max_steps(s);
                while (!ex.done() && w.steps() < max_steps) {
                    w.step(ex.act(w));
                    states.push_back(w);
                }
                if (states.empty()) continue;
                for (int m = 0; m < opt.mid_states && states.size() > 1; ++m)
                    add_scene(states[r.below(states.size() - 1)], t, id, vqa_stage::mid, r);
                add_scene(states.back(), t, id, vqa_stage::end, r);
            }
        }
    return set;
}

// Share of the most frequent answer per type (the best constant answer), and the count per type.
struct vqa_majority {
    std::array<double, n_vqa_types> share{};
    std::array<std::string, n_vqa_types> answer;
    std::array<std::size_t, n_vqa_types> count{};
    double overall = 0;  // the per-type majority answers applied to the whole set
};
inline vqa_majority vqa_majority_baseline(const vqa_set& set) {
    vqa_majority m;
    std::array<std::vector<std::pair<std::string, std::size_t>>, n_vqa_types> c;
    for (const auto& s : set.samples) {
        auto& v = c[static_cast<std::size_t>(s.type)];
        auto it = std::find_if(v.begin(), v.end(), [&](const auto& p) { return p.first == s.answer; });
        if (it == v.end()) v.emplace_back(s.answer, 1);
        else ++it->second;
        ++m.count[static_cast<std::size_t>(s.type)];
    }
    std::size_t hit = 0;
    for (std::size_t k = 0; k < n_vqa_types; ++k) {
        std::size_t best = 0;
        for (const auto& [a, n] : c[k])
            if (n > best) {
                best = n;
                m.answer[k] = a;
            }
        hit += best;
        m.share[k] = m.count[k] ? double(best) / double(m.count[k]) : 0.0;
    }
    m.overall = set.samples.empty() ? 0.0 : double(hit) / double(set.samples.size());
    return m;
}

// ---- batches, training, accuracy ----------------------------------------------------------------

template <class Cfg>
struct vqa_batch {
    using bb_t = backbone<Cfg>;
    std::size_t batch = 0;
    std::vector<float> image, wrist, proprio;   // (B, H*W*3), (B, H*W*3), (B, proprio_dim)
    std::vector<std::int32_t> text;              // (B*L)
    std::vector<std::uint8_t> valid;             // (B*L)
    std::vector<int> target;                     // (B) answer ids
    std::vector<std::size_t> answer_token;       // (B) token index of the answer position

    void fill(const vqa_set& set, std::span<const std::size_t> idx) {
        constexpr std::size_t L = bb_t::text_tokens, P = bb_t::image_dim;
        VLAT_CHECK(set.text_tokens == L, "vqa_batch: the set's text slot has " << set.text_tokens << " tokens, the backbone " << L);
        batch = idx.size();
        image.resize(batch * P);
        if constexpr (bb_t::has_wrist) wrist.resize(batch * P);
        proprio.resize(batch * bb_t::proprio_cols, 0.f);
        text.resize(batch * L);
        valid.resize(batch * L);
        target.resize(batch);
        answer_token.resize(batch);
        for (std::size_t b = 0; b < batch; ++b) {
            VLAT_CHECK(idx[b] < set.samples.size(), "vqa_batch: sample " << idx[b] << " of " << set.samples.size());
            const vqa_sample& s = set.samples[idx[b]];
            const vqa_scene& sc = set.scenes[s.scene];
            VLAT_CHECK(sc.agentview.pixels.size() == P && sc.wrist.pixels.size() == P,
                       "vqa_batch: scene " << s.scene << " is " << sc.agentview.width << "x" << sc.agentview.height
                                           << ", the backbone reads " << Cfg::image_size << "x" << Cfg::image_size);
            bb_t::pixels_to_float(sc.agentview.pixels, std::span<float>(image).subspan(b * P, P));
            if constexpr (bb_t::has_wrist) bb_t::pixels_to_float(sc.wrist.pixels, std::span<float>(wrist).subspan(b * P, P));
            if constexpr (bb_t::has_proprio)
                for (std::size_t k = 0; k < bb_t::proprio_dim; ++k) proprio[b * bb_t::proprio_dim + k] = k < 8 ? sc.proprio[k] : 0.f;
            std::copy(s.ids.begin(), s.ids.end(), text.begin() + std::ptrdiff_t(b * L));
            std::copy(s.valid.begin(), s.valid.end(), valid.begin() + std::ptrdiff_t(b * L));
            target[b] = s.answer_id;
            answer_token[b] = bb_t::layout().text.begin + s.words - 1;
        }
    }
    typename bb_t::input input() const {
        typename bb_t::input in;
        in.batch = batch;
        in.image = {image.data(), batch};
        if constexpr (bb_t::has_wrist) in.wrist = {wrist.data(), batch};
        if constexpr (bb_t::has_proprio) in.proprio = {proprio.data(), batch};
        in.text = text;
        in.text_valid = valid.data();
        return in;
    }
};

// Forward of a batch up to the answer logits (B, V), all in ws; c and lc are filled for backward.
template <class Cfg>
dmatrix_view<float> vqa_logits(const backbone<Cfg>& bb, const vqa_batch<Cfg>& xb, typename backbone<Cfg>::cache& c,
                               typename backbone<Cfg>::lm_cache& lc, workspace& ws) {
    constexpr std::size_t D = Cfg::dim;
    bb.forward(xb.input(), c, ws);
    auto h = ws.alloc_matrix<float, D>(xb.batch);  // (B, D) rows at the answer positions
    for (std::size_t b = 0; b < xb.batch; ++b)
        std::memcpy(h.row(b), c.out.row(backbone<Cfg>::row(b, xb.answer_token[b])), D * sizeof(float));
    auto logits = ws.alloc_dmatrix<float>(xb.batch, bb.vocab_size());
    bb.lm_forward(h, logits, lc, ws);
    return logits;
}

// Mean cross-entropy of the batch's answers; with backward, ACCUMULATES the parameter gradients
// (the answer rows' gradient goes through lm_backward, is scattered into a zero (B*T, D) gradient
// of c.out, and goes through backbone::backward). Activations live in ws (the caller resets it).
template <class Cfg>
float vqa_loss(backbone<Cfg>& bb, const vqa_batch<Cfg>& xb, workspace& ws, bool backward = true) {
    constexpr std::size_t D = Cfg::dim, T = backbone<Cfg>::T;
    typename backbone<Cfg>::cache c;
    typename backbone<Cfg>::lm_cache lc;
    auto logits = vqa_logits(bb, xb, c, lc, ws);
    if (!backward) return train::cross_entropy(logits, xb.target);
    auto dlogits = ws.alloc_dmatrix<float>(xb.batch, bb.vocab_size());
    const float loss = train::cross_entropy(logits, xb.target, dlogits);
    auto dh = ws.alloc_matrix<float, D>(xb.batch);
    bb.lm_backward(lc, dlogits, dh, ws);
    auto dout = ws.alloc_matrix<float, D>(xb.batch * T);
    std::fill(dout.data(), dout.data() + dout.rows() * D, 0.f);
    for (std::size_t b = 0; b < xb.batch; ++b)
        std::memcpy(dout.row(backbone<Cfg>::row(b, xb.answer_token[b])), dh.row(b), D * sizeof(float));
    bb.backward(c, dout, ws);
    return loss;
}

struct vqa_train_options {
    std::size_t steps = 1500;
    std::size_t batch = 32;
    double lr = 2e-3;               // peak of the warmup-cosine schedule
    std::size_t warmup = 75;
    double floor_lr = 1e-5;
    double weight_decay = 0.01;
    double clip_norm = 1.0;
    std::uint64_t seed = 0;         // minibatch draws
};
struct vqa_step_log {
    std::size_t step = 0;
    float loss = 0;
    double lr = 0, grad_norm = 0, seconds = 0;  // seconds since the start
};

// Trains bb on set (see the file header); on_step (may be empty) sees every step. Returns the mean
// loss of the last min(50, steps) steps.
template <class Cfg>
double train_vqa(backbone<Cfg>& bb, const vqa_set& set, const vqa_train_options& opt,
                 const std::function<void(const vqa_step_log&)>& on_step = {}) {
    VLAT_CHECK(!set.samples.empty() && opt.batch > 0 && opt.steps > opt.warmup,
               "train_vqa: " << set.samples.size() << " samples, batch " << opt.batch << ", steps " << opt.steps << " (warmup "
                             << opt.warmup << ")");
    VLAT_CHECK(bb.vocab_size() > 0, "train_vqa: backbone vocabulary not set");
    train::adamw_config ac;
    ac.lr = opt.lr;
    ac.weight_decay = opt.weight_decay;
    train::adamw optim(bb, ac);
    const train::warmup_cosine_schedule sched(opt.lr, opt.warmup, opt.steps, opt.floor_lr);
    vlat::rng r(opt.seed ^ 0x7651A7ull);
    vqa_batch<Cfg> xb;
    std::vector<std::size_t> idx(opt.batch);
    workspace ws;
    const auto t0 = std::chrono::steady_clock::now();
    double tail = 0;
    std::size_t tail_n = 0;
    for (std::size_t step = 0; step < opt.steps; ++step) {
        for (auto& i : idx) i = static_cast<std::size_t>(r.below(set.samples.size()));
        xb.fill(set, idx);
        ws.reset();
        train::zero_grad(bb);
        const float loss = vqa_loss(bb, xb, ws);
        const double gn = opt.clip_norm > 0 ? train::clip_grad_norm(bb, opt.clip_norm) : train::grad_norm(bb);
        const double lr = sched(step);
        optim.set_lr(lr);
        optim.step(bb);
        if (step + std::min<std::size_t>(50, opt.steps) >= opt.steps) {
            tail += loss;
            ++tail_n;
        }
        if (on_step) {
            vqa_step_log l;
            l.step = step;
            l.loss = loss;
            l.lr = lr;
            l.grad_norm = gn;
            l.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
            on_step(l);
        }
    }
    return tail / double(tail_n);
}

struct vqa_scores {
    std::array<std::size_t, n_vqa_types> count{}, correct{};
    std::size_t total = 0, total_correct = 0;
    double accuracy() const { return total ? double(total_correct) / double(total) : 0.0; }
    double accuracy(vqa_type t) const {
        const auto k = static_cast<std::size_t>(t);
        return count[k] ? double(correct[k]) / double(count[k]) : 0.0;
    }
};

// Argmax answer id (over the whole vocabulary) of every sample; batch forward of `batch` samples.
template <class Cfg>
std::vector<std::int32_t> vqa_predict(const backbone<Cfg>& bb, const vqa_set& set, std::size_t batch = 64) {
    VLAT_CHECK(batch > 0, "vqa_predict: batch must be > 0");
    std::vector<std::int32_t> pred;
    pred.reserve(set.samples.size());
    vqa_batch<Cfg> xb;
    workspace ws;
    typename backbone<Cfg>::cache c;
    typename backbone<Cfg>::lm_cache lc;
    std::vector<std::size_t> idx;
    for (std::size_t start = 0; start < set.samples.size(); start += batch) {
        idx.clear();
        for (std::size_t i = start; i < std::min(set.samples.size(), start + batch); ++i) idx.push_back(i);
        xb.fill(set, idx);
        ws.reset();
        const auto logits = vqa_logits(bb, xb, c, lc, ws);
        for (std::size_t b = 0; b < xb.batch; ++b) {
            const float* z = logits.row(b);
            pred.push_back(static_cast<std::int32_t>(std::max_element(z, z + logits.cols()) - z));
        }
    }
    return pred;
}

// Accuracy of predicted answer ids (one per sample), overall and per type.
inline vqa_scores vqa_score(const vqa_set& set, std::span<const std::int32_t> pred) {
    VLAT_CHECK(pred.size() == set.samples.size(), "vqa_score: " << pred.size() << " predictions for " << set.samples.size() << " samples");
    vqa_scores s;
    for (std::size_t i = 0; i < pred.size(); ++i) {
        const auto k = static_cast<std::size_t>(set.samples[i].type);
        const bool ok = pred[i] == set.samples[i].answer_id;
        ++s.count[k];
        ++s.total;
        s.correct[k] += ok;
        s.total_correct += ok;
    }
    return s;
}

// Argmax answer accuracy over the set, overall and per type; batch forward of `batch` samples.
template <class Cfg>
vqa_scores vqa_accuracy(const backbone<Cfg>& bb, const vqa_set& set, std::size_t batch = 64) {
    const std::vector<std::int32_t> pred = vqa_predict(bb, set, batch);
    return vqa_score(set, pred);
}

}  // namespace vlat::recipes
