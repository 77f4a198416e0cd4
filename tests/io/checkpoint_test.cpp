// Checkpoints: weights + config + normalization JSON + AdamW state round-trip so that training
// resumes bit-identically; malformed checkpoints are rejected before anything changes.
#include <catch2/catch.hpp>

#include <cstdio>
#include <string>
#include <vector>

#include <unistd.h>

#include "vlat/core/param.hpp"
#include "vlat/io/checkpoint.hpp"
#include "vlat/train/optim.hpp"

using Catch::Matchers::Contains;

namespace {

struct net {
    vlat::param<float, 2, 3> w;
    vlat::param<float, 2> b;
    template <class F>
    void visit_params(F&& f) {
        f("fc.weight", w);
        f("fc.bias", b);
    }
};

void fake_grads(net& m, int step) {
    for (std::size_t i = 0; i < 6; ++i) m.w.grad[i] = 0.1f * float(int(i) - step) + m.w.value[i];
    for (std::size_t i = 0; i < 2; ++i) m.b.grad[i] = 0.3f * float(step) - m.b.value[i];
}

std::vector<float> values(const net& m) {
    std::vector<float> v(m.w.value.begin(), m.w.value.end());
    v.insert(v.end(), m.b.value.begin(), m.b.value.end());
    return v;
}

std::string temp_path(const char* tag) {
    return std::string("/tmp/vlat_ckpt_") + tag + "_" + std::to_string(::getpid()) + ".safetensors";
}

}  // namespace

TEST_CASE("checkpoint: weights, config, normalization and AdamW state resume bit-identically", "[io]") {
    net a;
    for (std::size_t i = 0; i < 6; ++i) a.w.value[i] = 0.25f * float(i) - 0.5f;
    a.b.value[0] = 1.f;
    vlat::train::adamw opt_a(a);
    for (int s = 0; s < 3; ++s) {
        fake_grads(a, s);
        opt_a.step(a);
    }
    vlat::io::checkpoint_meta meta;
    meta.config.set("width", vlat::io::json::value::make_number(std::uint64_t(3)));
    meta.config.set("activation", vlat::io::json::value::make_string("gelu_tanh"));
    auto mean = vlat::io::json::value::make_array();
    mean.push_back(vlat::io::json::value::make_number(0.125));
    mean.push_back(vlat::io::json::value::make_number(-2.5));
    auto action = vlat::io::json::value::make_object();
    action.set("mean", mean);
    meta.normalization.set("action", action);
    meta.extra["run"] = "seed 7";
    const std::string path = temp_path("resume");
    vlat::io::save_checkpoint(path, a, meta, opt_a);

    const auto file = vlat::io::safetensors_view::load(path);
    CHECK(file.contains("optimizer.exp_avg.fc.weight"));
    CHECK(file.contains("optimizer.exp_avg_sq.fc.bias"));
    CHECK(file.metadata().at("vlat.optimizer.steps") == R"({"fc.weight":3,"fc.bias":3})");

    net b;
    vlat::train::adamw opt_b(b);
    const auto got = vlat::io::load_checkpoint(path, b, opt_b);
    CHECK(values(b) == values(a));
    CHECK(got.config.at("width").as_u64() == 3);
    CHECK(got.config.at("activation").as_string() == "gelu_tanh");
    CHECK(got.normalization.at("action").at("mean").as_array()[1].as_double() == -2.5);
    CHECK(got.extra.at("run") == "seed 7");
    CHECK(opt_b.slots()[0].step == 3);
    for (int s = 3; s < 6; ++s) {
        fake_grads(a, s);
        fake_grads(b, s);
        opt_a.step(a);
        opt_b.step(b);
    }
    CHECK(values(b) == values(a));  // same state, same arithmetic: bit-identical

    net c;  // weights only: optimizer tensors are not "unexpected"
    const auto wmeta = vlat::io::load_checkpoint(path, c);
    CHECK(wmeta.config.at("width").as_u64() == 3);
    std::remove(path.c_str());
}

TEST_CASE("checkpoint: a malformed checkpoint is rejected and nothing is overwritten", "[io]") {
    net m;
    m.w.value.fill(5.f);
    m.b.value.fill(6.f);
    vlat::train::adamw opt(m);
    opt.slots()[0].step = 11;
    opt.slots()[0].buffers[0].fill(0.5f);
    const auto before = values(m);
    const std::string path = temp_path("bad");
    std::vector<float> w(6, 1.f), bias(2, 2.f), st6(6, 3.f), st2(2, 4.f);

    auto base_writer = [&] {
        vlat::io::safetensors_writer wr;
        wr.add("fc.weight", {2, 3}, w.data());
        wr.add("fc.bias", {2}, bias.data());
        wr.set_metadata("vlat.checkpoint", "1");
        wr.set_metadata("vlat.config", "{}");
        wr.set_metadata("vlat.normalization", "{}");
        return wr;
    };
    SECTION("config that is not JSON") {
        auto wr = base_writer();
        wr.set_metadata("vlat.config", R"({"width": 3,})");
        wr.write(path);
        CHECK_THROWS_WITH(vlat::io::load_checkpoint(path, m), Contains("metadata 'vlat.config'") && Contains("expected a string key at byte 12"));
    }
    SECTION("not a checkpoint") {
        vlat::io::safetensors_writer wr;
        wr.add("fc.weight", {2, 3}, w.data());
        wr.add("fc.bias", {2}, bias.data());
        wr.write(path);
        CHECK_THROWS_WITH(vlat::io::load_checkpoint(path, m), Contains("not a vlat checkpoint"));
    }
    SECTION("optimizer state missing one tensor: weights are not written either") {
        auto wr = base_writer();
        wr.set_metadata("vlat.optimizer.steps", R"({"fc.weight":2,"fc.bias":2})");
        wr.add("optimizer.exp_avg.fc.weight", {2, 3}, st6.data());
        wr.add("optimizer.exp_avg_sq.fc.weight", {2, 3}, st6.data());
        wr.add("optimizer.exp_avg.fc.bias", {2}, st2.data());
        wr.write(path);
        CHECK_THROWS_WITH(vlat::io::load_checkpoint(path, m, opt), Contains("'optimizer.exp_avg_sq.fc.bias' missing from file"));
        CHECK(opt.slots()[0].step == 11);
        CHECK(opt.slots()[0].buffers[0][0] == 0.5f);
    }
    SECTION("bad step count") {
        auto wr = base_writer();
        wr.set_metadata("vlat.optimizer.steps", R"({"fc.weight":-2,"fc.bias":2})");
        wr.write(path);
        CHECK_THROWS_WITH(vlat::io::load_checkpoint(path, m, opt), Contains("optimizer step for 'fc.weight' missing or not a non-negative integer"));
    }
    SECTION("weights-only checkpoint asked for optimizer state") {
        base_writer().write(path);
        CHECK_THROWS_WITH(vlat::io::load_checkpoint(path, m, opt), Contains("no optimizer state"));
    }
    SECTION("mis-shaped weight") {
        vlat::io::safetensors_writer wr;
        wr.add("fc.weight", {3, 2}, w.data());
        wr.add("fc.bias", {2}, bias.data());
        wr.set_metadata("vlat.checkpoint", "1");
        wr.set_metadata("vlat.config", "{}");
        wr.set_metadata("vlat.normalization", "{}");
        wr.write(path);
        CHECK_THROWS_WITH(vlat::io::load_checkpoint(path, m), Contains("'fc.weight': file has F32 [3, 2], model expects F32 [2, 3]"));
    }
    CHECK(values(m) == before);
    CHECK(opt.slots()[0].step == 11);
    std::remove(path.c_str());
}

TEST_CASE("checkpoint: SGD momentum buffers round-trip under torch's state names", "[io]") {
    net a;
    a.w.value.fill(0.5f);
    vlat::train::sgd opt_a(a, {.lr = 0.1, .momentum = 0.9, .dampening = 0, .weight_decay = 0, .nesterov = true});
    for (int s = 0; s < 2; ++s) {
        fake_grads(a, s);
        opt_a.step(a);
    }
    const std::string path = temp_path("sgd");
    vlat::io::save_checkpoint(path, a, {}, opt_a);
    CHECK(vlat::io::safetensors_view::load(path).contains("optimizer.momentum_buffer.fc.weight"));
    net b;
    vlat::train::sgd opt_b(b, {.lr = 0.1, .momentum = 0.9, .dampening = 0, .weight_decay = 0, .nesterov = true});
    vlat::io::load_checkpoint(path, b, opt_b);
    fake_grads(a, 2);
    fake_grads(b, 2);
    opt_a.step(a);
    opt_b.step(b);
    CHECK(values(b) == values(a));
    std::remove(path.c_str());
}
