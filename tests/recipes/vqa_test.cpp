// VQA pretraining: question ground truth, generator determinism and balance, training, checkpoint.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cstdint>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "support/test_util.hpp"
#include "vlat/analysis/acl.hpp"
#include "vlat/policies/presets.hpp"
#include "vlat/policies/vocabulary.hpp"
#include "vlat/recipes/anchor_align.hpp"
#include "vlat/recipes/vqa.hpp"
#include "vlat/sim/tasks.hpp"
#include "vlat/sim/world.hpp"
#include "vlat/train/grad_check.hpp"

using namespace vlat;
using namespace vlat::test;
using recipes::vqa_type;
using policies::word_tokenizer;

namespace {

// 64 x 64 frames in 16 x 16 patches: 16 + 16 patches + proprio + 20 words + CLS = 54 tokens, D = 32.
using small_cfg = policies::backbone_config<32, 2, 64, 1, 20, 1, 1, true, false, gelu_erf, 64, 16, 8>;

const word_tokenizer& tok() {
    static const word_tokenizer t = policies::world_tokenizer();
    return t;
}

// The answer of `question` among the world's questions; "" when it is not asked.
std::string answer_of(const sim::world& w, const std::string& question) {
    for (const auto& q : recipes::vqa_questions(w))
        if (q.question == question) return q.answer;
    return {};
}

const recipes::vqa_set& small_set() {
    static const recipes::vqa_set s = [] {
        recipes::vqa_options o;
        o.init_count = 1;
        o.mid_states = 1;
        o.seed = 11;
        return recipes::make_vqa_set(tok(), o);
    }();
    return s;
}

// The short training run of the tests below: 500 steps of batch 16 at lr 2e-3.
recipes::vqa_train_options short_run() {
    recipes::vqa_train_options o;
    o.steps = 500;
    o.batch = 16;
    o.warmup = 20;
    o.lr = 2e-3;
    o.seed = 5;
    return o;
}

}  // namespace

TEST_CASE("vqa: ground truth on a hand-built scene", "[policies]") {
    sim::world w;
    sim::add_cabinet(w, 0.06, -0.22);
    const int plate = sim::place(w, sim::make_asset("plate", "plate_1"), -0.10, 0.0);
    const int bowl = sim::place(w, sim::make_asset("akita_black_bowl", "akita_black_bowl_1"), -0.10, 0.20);
    const int soup = sim::place(w, sim::make_asset("alphabet_soup", "alphabet_soup_1"), -0.34, 0.0);
    w.set_goal({{sim::pred_kind::on, bowl, plate}});

    CHECK(answer_of(w, "what color is the plate") == "white");
    CHECK(answer_of(w, "what color is the black bowl") == "black");
    CHECK(answer_of(w, "what color is the alphabet soup") == "red");
    // Bowl at +y of the plate: the robot's left; soup at -x of the plate: toward the robot (back).
    CHECK(answer_of(w, "where is the black bowl relative to the plate") == "left");
    CHECK(answer_of(w, "where is the plate relative to the black bowl") == "right");
    CHECK(answer_of(w, "where is the alphabet soup relative to the plate") == "back");
    CHECK(answer_of(w, "where is the plate relative to the alphabet soup") == "front");
    CHECK(answer_of(w, "is the black bowl left of the plate") == "yes");
    CHECK(answer_of(w, "is the black bowl right of the plate") == "no");
    CHECK(answer_of(w, "is the alphabet soup behind the plate") == "yes");
    CHECK(answer_of(w, "is the alphabet soup in front of the plate") == "no");
    CHECK(answer_of(w, "where is the black bowl relative to the alphabet soup").empty());  // no dominant axis (0.24, 0.20)
    CHECK(answer_of(w, "what is on the plate") == "nothing");
    CHECK(answer_of(w, "what is in the black bowl") == "nothing");
    CHECK(answer_of(w, "what is nearest to the plate") == "bowl");  // bowl 0.20 m away, soup 0.24 m
    // Drawers: all shut, then the top one opened.
    CHECK(answer_of(w, "is the top drawer open") == "no");
    w.set_joint(w.require("wooden_cabinet_top_drawer"), -0.16);
    CHECK(answer_of(w, "is the top drawer open") == "yes");
    CHECK(answer_of(w, "is the middle drawer open") == "no");
    w.set_joint(w.require("wooden_cabinet_middle_drawer"), -0.08);  // half open: not asked
    CHECK(answer_of(w, "is the middle drawer open").empty());
    CHECK(answer_of(w, "what is in the top drawer") == "nothing");
    // The goal, then the bowl moved onto the plate.
    CHECK(answer_of(w, "task done black bowl on plate") == "no");
    w.pop_body();  // the soup
    w.pop_body();  // the bowl
    const int bowl2 = sim::place(w, sim::make_asset("akita_black_bowl", "akita_black_bowl_1"), -0.10, 0.0, 0, plate);
    CHECK(bowl2 == bowl);
    CHECK(answer_of(w, "task done black bowl on plate") == "yes");
    CHECK(answer_of(w, "what is on the plate") == "bowl");
    // Gripper direction: an object straight below the TCP, then one far to its left.
    const sim::vec3 tcp = w.tcp().translation();
    const int mug = sim::place(w, sim::make_asset("white_mug", "white_mug_1"), tcp.x(), tcp.y());
    CHECK(answer_of(w, "which way is the white mug from the gripper") == "down");
    w.translate_tree(mug, sim::vec3(0, 0.6, 0));
    CHECK(answer_of(w, "which way is the white mug from the gripper") == "left");
    (void)soup;
}

TEST_CASE("vqa: bodies in a shut drawer are not asked about", "[policies]") {
    sim::world w;
    sim::add_cabinet(w, 0.06, -0.22);
    const int d = w.require("wooden_cabinet_bottom_drawer");
    w.set_joint(d, -0.16);
    sim::place(w, sim::make_asset("white_mug", "white_mug_1"), w[d].pos.x(), w[d].pos.y(), 0, d);
    CHECK(answer_of(w, "what color is the white mug") == "white");
    CHECK(answer_of(w, "what is in the bottom drawer") == "mug");
    w.set_joint(d, 0.0);
    CHECK(recipes::vqa_hidden(w, w.require("white_mug_1")));
    CHECK(answer_of(w, "what color is the white mug").empty());
    CHECK(answer_of(w, "what is in the bottom drawer").empty());  // a shut drawer is not a visible receptacle
    CHECK(answer_of(w, "is the bottom drawer open") == "no");
}

TEST_CASE("vqa: generator is deterministic, covers every type, answers are vocabulary words", "[policies]") {
    const auto& a = small_set();
    recipes::vqa_options o;
    o.init_count = 1;
    o.mid_states = 1;
    o.seed = 11;
    const auto b = recipes::make_vqa_set(tok(), o);
    REQUIRE(a.samples.size() == b.samples.size());
    REQUIRE(a.scenes.size() == b.scenes.size());
    CHECK(a.scenes.size() == 40 * 3);
    for (std::size_t i = 0; i < a.samples.size(); ++i) {
        CHECK(a.samples[i].question == b.samples[i].question);
        CHECK(a.samples[i].answer_id == b.samples[i].answer_id);
    }
    for (std::size_t i = 0; i < a.scenes.size(); ++i) {
        CHECK(a.scenes[i].agentview.pixels == b.scenes[i].agentview.pixels);
        CHECK(a.scenes[i].wrist.pixels == b.scenes[i].wrist.pixels);
    }
    o.seed = 12;
    const auto c = recipes::make_vqa_set(tok(), o);
    std::size_t differ = 0;
    for (std::size_t i = 0; i < std::min(a.samples.size(), c.samples.size()); ++i) differ += a.samples[i].question != c.samples[i].question;
    CHECK(differ > 0);

    const auto counts = a.count();
    for (vqa_type t : recipes::all_vqa_types) {
        INFO(recipes::vqa_type_name(t));
        CHECK(counts[static_cast<std::size_t>(t)] >= 20);
    }
    std::size_t done_yes = 0, stages[3] = {0, 0, 0};
    for (const auto& s : a.samples) {
        INFO(s.question << " -> " << s.answer);
        REQUIRE(s.answer_id >= 2);
        REQUIRE(std::size_t(s.answer_id) < tok().size());
        CHECK(tok().word(s.answer_id) == s.answer);
        CHECK(word_tokenizer::split(s.answer).size() == 1);
        CHECK(s.words == word_tokenizer::split(s.question).size());
        CHECK(tok().decode(s.ids) == s.question);
        CHECK(s.valid[s.words - 1] == 1);
        if (s.words < s.valid.size()) CHECK(s.valid[s.words] == 0);
        if (s.type == vqa_type::task_done && s.answer == "yes") ++done_yes;
        ++stages[static_cast<std::size_t>(a.scenes[s.scene].stage)];
    }
    CHECK(done_yes > 0);
    for (auto n : stages) CHECK(n > 0);
}

TEST_CASE("vqa: answers are balanced within every type", "[policies]") {
    const auto m = recipes::vqa_majority_baseline(small_set());
    for (vqa_type t : recipes::all_vqa_types) {
        const auto k = static_cast<std::size_t>(t);
        INFO(recipes::vqa_type_name(t) << ": majority '" << m.answer[k] << "' " << m.share[k] << " of " << m.count[k]);
        CHECK(m.share[k] <= 0.5 + 1.0 / double(m.count[k]));
    }
    CHECK(m.overall < 0.5);
}

TEST_CASE("vqa: the loss is read at the last valid text token, and its gradients check", "[policies]") {
    using BB = policies::backbone<small_cfg>;
    const auto& set = small_set();
    // Three questions of different lengths.
    std::vector<std::size_t> idx;
    for (std::size_t i = 0; i < set.samples.size() && idx.size() < 3; ++i)
        if (std::none_of(idx.begin(), idx.end(), [&](std::size_t j) { return set.samples[j].words == set.samples[i].words; }))
            idx.push_back(i);
    REQUIRE(idx.size() == 3);
    recipes::vqa_batch<small_cfg> xb;
    xb.fill(set, idx);
    for (std::size_t b = 0; b < 3; ++b) {
        CHECK(xb.answer_token[b] == BB::layout().text.begin + set.samples[idx[b]].words - 1);
        CHECK(xb.valid[b * small_cfg::text_tokens + set.samples[idx[b]].words - 1] == 1);
        CHECK(xb.target[b] == set.samples[idx[b]].answer_id);
    }
    BB bb(tok().size());
    rng r(test_seed(25));
    bb.init(r);
    workspace ws;
    auto loss = [&] {
        ws.reset();
        return double(recipes::vqa_loss(bb, xb, ws, false));
    };
    auto backward = [&] {
        ws.reset();
        recipes::vqa_loss(bb, xb, ws, true);
    };
    grad_check_options o;
    o.abs_floor = 2e-2;  // as the backbone's own check: float rounding through every block
    const auto rep = check_gradients(bb, loss, backward, {}, o);
    INFO(rep.str());
    CHECK(rep.passed());
    // A token after the answer position changes nothing when it is padding (masked as a key).
    const double l0 = loss();
    const std::size_t pad = xb.answer_token[0] - BB::layout().text.begin + 1;
    if (pad < small_cfg::text_tokens) {
        xb.text[pad] = tok().id("plate");
        CHECK(loss() == l0);
    }
}

TEST_CASE("vqa: a short training run beats the majority baseline", "[policies]") {
    const auto& set = small_set();
    policies::backbone<small_cfg> bb(tok().size());
    rng r(test_seed(21));
    bb.init(r);
    const auto before = recipes::vqa_accuracy(bb, set);
    const recipes::vqa_train_options o = short_run();
    float first = 0;
    const double last = recipes::train_vqa(bb, set, o, [&](const recipes::vqa_step_log& l) {
        if (l.step == 0) first = l.loss;
    });
    const auto after = recipes::vqa_accuracy(bb, set);
    const auto m = recipes::vqa_majority_baseline(set);
    INFO("loss " << first << " -> " << last << ", accuracy " << before.accuracy() << " -> " << after.accuracy() << ", majority "
                 << m.overall << ", colour " << after.accuracy(vqa_type::colour));
    CHECK(last < 0.6 * first);
    CHECK(after.accuracy() > m.overall + 0.10);
    CHECK(after.accuracy(vqa_type::colour) > 0.7);  // colours are a function of the noun
}

TEST_CASE("vqa: pretrained backbone checkpoint round trip with the vocabulary", "[policies]") {
    using BB = policies::backbone<small_cfg>;
    BB bb(tok().size());
    rng r(test_seed(31));
    bb.init(r);
    const auto path = (std::filesystem::temp_directory_path() / "vlat_policies_vqa_backbone.safetensors").string();
    policies::save_pretrained_backbone(path, bb, tok(), {{"vqa.note", "test"}});
    const auto back = policies::load_pretrained_backbone<small_cfg>(path);
    CHECK(back.tokenizer.to_string() == tok().to_string());
    CHECK(back.meta.extra.at("vqa.note") == "test");
    CHECK(back.meta.config.at("dim").as_u64() == 32);
    std::vector<float> va, vb;
    bb.visit_params([&](std::string_view, const auto& p) { va.insert(va.end(), p.value.span().begin(), p.value.span().end()); });
    back.model.visit_params([&](std::string_view, const auto& p) { vb.insert(vb.end(), p.value.span().begin(), p.value.span().end()); });
    CHECK(va == vb);
    const auto a1 = recipes::vqa_accuracy(bb, small_set(), 4);
    const auto a2 = recipes::vqa_accuracy(back.model, small_set(), 4);
    CHECK(a1.total_correct == a2.total_correct);
    // Another config is refused, naming the field.
    using other_cfg = policies::backbone_config<32, 2, 64, 2, 16, 1, 1, true, false, gelu_erf, 64, 16, 8>;
    CHECK_THROWS_WITH(policies::load_pretrained_backbone<other_cfg>(path), Catch::Contains("n_blocks"));
    std::filesystem::remove(path);
    CHECK_THROWS_AS(policies::load_pretrained_backbone<small_cfg>(path), vlat::error);
}

TEST_CASE("vqa: the tiny VLM pretrains above the baseline on held-out scenes", "[policies][slow]") {
    recipes::vqa_options o;
    o.init_count = 3;
    o.seed = 1;
    const auto train_set = recipes::make_vqa_set(tok(), o);
    o.init_begin = 0;
    o.init_count = 1;
    const auto eval_set = recipes::make_vqa_set(tok(), o);
    policies::tiny_vlm bb(tok().size());
    rng r(test_seed(41));
    bb.init(r);
    recipes::vqa_train_options t;
    t.steps = 300;
    t.seed = 2;
    recipes::train_vqa(bb, train_set, t);
    const auto acc = recipes::vqa_accuracy(bb, eval_set);
    const auto m = recipes::vqa_majority_baseline(eval_set);
    INFO("held-out accuracy " << acc.accuracy() << ", majority " << m.overall);
    CHECK(acc.accuracy() > m.overall + 0.10);
}

TEST_CASE("vqa: the erosion measurement falls when the adapters destroy the language knowledge", "[policies]") {
    // The measurement of the erosion curve (examples/anchor_align): held-out VQA accuracy of the
    // finetuned LoRA backbone. Pretrain, copy into the LoRA twin, then overwrite the adapters.
    using lora_cfg = policies::backbone_config<32, 2, 64, 1, 20, 1, 1, true, false, gelu_erf, 64, 16, 8, lora_config{.rank = 4, .alpha = 8}>;
    const auto& set = small_set();
    policies::backbone<small_cfg> pre(tok().size());
    rng r(test_seed(21));
    pre.init(r);
    const recipes::vqa_train_options o = short_run();
    recipes::train_vqa(pre, set, o, [](const recipes::vqa_step_log&) {});
    const double base = recipes::vqa_accuracy(pre, set).accuracy();
    const double majority = recipes::vqa_majority_baseline(set).overall;
    REQUIRE(base > majority + 0.10);

    policies::backbone<lora_cfg> ft(tok().size());
    ft.init(r);
    recipes::copy_base_weights(pre, ft);
    ft.init_adapters(r);
    CHECK(recipes::vqa_accuracy(ft, set).accuracy() == base);  // B = 0: the pretrained backbone exactly
    std::size_t k = 0;
    ft.visit_params([&](std::string_view n, auto& p) {
        if (n.find("lora_B") == std::string_view::npos) return;
        const auto v = random_vector(p.value.size(), test_seed(40 + k++), -2.f, 2.f);
        std::copy(v.begin(), v.end(), p.value.data());
    });
    REQUIRE(k > 0);
    const double eroded = recipes::vqa_accuracy(ft, set).accuracy();
    INFO("pretrained " << base << ", destroyed " << eroded << ", majority " << majority);
    CHECK(eroded < base - 0.25);
    CHECK(eroded < majority + 0.05);
    // With the adapters off the measurement reads the pretrained backbone again.
    ft.set_adapters_enabled(false);
    CHECK(recipes::vqa_accuracy(ft, set).accuracy() == base);
}

TEST_CASE("vqa: every ACL question is made of world-vocabulary words and fits the text slot", "[policies]") {
    sim::world w;
    for (sim::suite s : sim::all_suites)
        for (int k = 0; k < sim::tasks_per_suite; ++k) {
            sim::make_init_state(w, sim::get_task(s, k), 0);
            for (auto ph : analysis::all_acl_phases) {
                const std::string q = analysis::acl_question(ph, sim::vocab::goal_phrase(w));
                INFO(q);
                const auto words = word_tokenizer::split(q);
                CHECK(words.size() <= small_cfg::text_tokens);
                for (const auto& wd : words) CHECK(tok().id(wd) != word_tokenizer::unk_id);
                for (auto a : analysis::acl_words(ph)) CHECK(tok().id(a) != word_tokenizer::unk_id);
            }
        }
}
