// World vocabulary, question templates, the fixed text slot.
#include <catch2/catch.hpp>

#include <cstdint>
#include <string>
#include <vector>

#include "vlat/policies/presets.hpp"
#include "vlat/policies/vocabulary.hpp"
#include "vlat/sim/perturb.hpp"
#include "vlat/sim/tasks.hpp"

using namespace vlat;
using policies::word_tokenizer;

TEST_CASE("world vocabulary covers every instruction, rewrite and question", "[policies]") {
    const word_tokenizer tok = policies::world_tokenizer();
    INFO("vocabulary of " << tok.size() << " words");
    CHECK(tok.size() > 100);
    CHECK(tok.size() < 1000);
    for (std::string_view w : word_tokenizer::required_words) CHECK(tok.contains(w));
    for (const auto& c : sim::vocab::colour_points) CHECK(tok.contains(c.name));
    CHECK(tok.contains("nothing"));
    sim::world w;
    std::size_t n_checked = 0;
    for (sim::suite s : sim::all_suites)
        for (int k = 0; k < sim::tasks_per_suite; ++k) {
            const sim::task_def& t = sim::get_task(s, k);
            for (sim::axis ax : {sim::axis::none, sim::axis::language, sim::axis::language_rephrase, sim::axis::task_swap, sim::axis::object_swap})
                for (int v = 0; v < 6; ++v) {
                    const sim::episode e = sim::make_episode(w, t, 3, {ax, ax == sim::axis::none ? 0 : 1 + v % 5, v});
                    INFO(e.task.language);
                    CHECK_NOTHROW(tok.encode(e.task.language, true));
                    ++n_checked;
                }
            // Every question of the scene fits the 16-word slot and encodes strictly.
            sim::make_init_state(w, t, 7);
            std::vector<std::string> qs;
            sim::vocab::append_questions(w, qs);
            for (const auto& q : qs) {
                INFO(q);
                CHECK(word_tokenizer::split(q).size() <= policies::tiny_vlm_config::text_tokens);
                CHECK_NOTHROW(tok.encode(q, true));
            }
        }
    CHECK(n_checked == 40 * 5 * 6);
    // Deterministic and independent of corpus order.
    CHECK(policies::world_tokenizer().to_string() == tok.to_string());
}

TEST_CASE("world vocabulary: colour names of the assets", "[policies]") {
    using sim::vocab::colour_name;
    auto col = [](std::string_view type) { return std::string(colour_name(sim::make_asset(type).rgb)); };
    CHECK(col("akita_black_bowl") == "black");
    CHECK(col("plate") == "white");
    CHECK(col("alphabet_soup") == "red");
    CHECK(col("ketchup") == "red");
    CHECK(col("cookies") == "orange");
    CHECK(col("tomato_sauce") == "orange");
    CHECK(col("butter") == "yellow");
    CHECK(col("yellow_white_mug") == "yellow");
    CHECK(col("salad_dressing") == "green");
    CHECK(col("wine_bottle") == "green");
    CHECK(col("basket") == "brown");
    CHECK(col("chocolate_pudding") == "brown");
    CHECK(col("bbq_sauce") == "brown");
    CHECK(col("moka_pot") == "grey");
    CHECK(col("caddy_compartment") == "blue");
    CHECK(col("milk") == "white");
    CHECK(sim::vocab::answer_word("tomato sauce") == "tomato");
    CHECK(sim::vocab::answer_word("black bowl") == "bowl");
}

TEST_CASE("direction words follow the robot frame (front +x, left +y, up +z)", "[policies]") {
    using sim::vocab::direction_word;
    CHECK(direction_word({0.10, 0.01, 0}, true) == "front");
    CHECK(direction_word({-0.10, 0.01, 0}, true) == "back");
    CHECK(direction_word({0.01, 0.10, 0}, true) == "left");
    CHECK(direction_word({0.01, -0.10, 0}, true) == "right");
    CHECK(direction_word({0.01, 0.02, 0.2}, false) == "up");
    CHECK(direction_word({0.01, 0.02, -0.2}, false) == "down");
    CHECK(direction_word({0.01, 0.02, -0.2}, true).empty());  // planar: neither x nor y is large
    CHECK(direction_word({0.10, 0.09, 0}, true).empty());     // no dominant axis
    CHECK(direction_word({0.02, 0.0, 0}, true).empty());      // too close
}

TEST_CASE("text slot keeps the first L words", "[policies]") {
    const word_tokenizer tok = policies::world_tokenizer();
    const auto s = policies::encode_instruction<4>(tok, "put the bowl on the plate");
    CHECK(s.words == 4);
    CHECK(s.dropped == 2);
    CHECK(s.last() == 3);
    CHECK(tok.decode(s.ids) == "put the bowl on");
    const auto t = policies::encode_instruction(tok, "turn on the stove");
    CHECK(t.words == 4);
    CHECK(t.dropped == 0);
    CHECK(t.valid[3] == 1);
    CHECK(t.valid[4] == 0);
    CHECK(t.ids[4] == word_tokenizer::pad_id);
    CHECK(tok.decode(t.ids) == "turn on the stove");
    const auto e = policies::encode_instruction(tok, "  ");
    CHECK(e.words == 0);
    CHECK_THROWS_AS(e.last(), vlat::error);
    const auto u = policies::encode_instruction(tok, "turn on the zzyzx");
    CHECK(u.ids[3] == word_tokenizer::unk_id);
}
