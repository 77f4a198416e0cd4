// Resuming and sharing an out_dir: a poisoned checkpoint is refused naming the file, a resume
// with a different training config is refused listing the keys (unless accepted on purpose), and
// a second run on a folder another run holds is refused naming the holder's pid.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <limits>
#include <span>
#include <stdexcept>
#include <string>
#include <system_error>
#include <vector>

#include <unistd.h>

#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/io/json.hpp"
#include "vlat/io/safetensors.hpp"
#include "vlat/train/trainer.hpp"

using Catch::Contains;

namespace {

// loss = sum_k (w_k - t_k)^2 with a target t drawn from the trainer's generator every step.
struct quad {
    vlat::param<float, 4, 3> w;
    template <class F>
    void visit_params(F&& f) {
        f("w", w);
    }
};

float quad_step(quad& m, vlat::rng& r) {
    float loss = 0;
    for (std::size_t k = 0; k < m.w.size(); ++k) {
        const float t = r.uniform(-1.f, 1.f);
        const float d = m.w.value[k] - t;
        loss += d * d;
        m.w.grad[k] += 2 * d;
    }
    return loss;
}

struct temp_dir {
    std::string path;
    temp_dir() {
        std::string t = (std::filesystem::temp_directory_path() / "vlat_resume_XXXXXX").string();
        REQUIRE(::mkdtemp(t.data()) != nullptr);
        path = t;
    }
    ~temp_dir() {
        std::error_code ec;
        std::filesystem::remove_all(path, ec);
    }
};

struct interrupted : std::runtime_error {
    using std::runtime_error::runtime_error;
};

vlat::train::trainer_config config(const std::string& dir) {
    vlat::train::trainer_config c;
    c.steps = 10;
    c.lr = 1e-2;
    c.warmup_steps = 0;
    c.checkpoint_every = 5;
    c.log_every = 1;
    c.progress = false;
    c.seed = 9;
    c.out_dir = dir;
    return c;
}

// Runs cfg until step 7 and stops: the checkpoint of step 5 is on disk.
void run_interrupted(const vlat::train::trainer_config& cfg) {
    quad m;
    vlat::train::trainer<quad> t(m, cfg);
    REQUIRE_THROWS_AS(t.run([](quad& mm, std::uint64_t s, vlat::rng& r) {
                          if (s == 7) throw interrupted("killed");
                          return quad_step(mm, r);
                      }),
                      interrupted);
}

// Rewrites metadata `key` of a checkpoint through edit(value) (tensors kept byte for byte).
template <class Edit>
void edit_metadata(const std::string& path, const std::string& key, Edit&& edit) {
    const vlat::io::safetensors_view f = vlat::io::safetensors_view::load(path);
    vlat::io::safetensors_writer w;
    for (const auto& e : f.entries()) {
        const auto d = f.data(e.name);
        w.add_raw(std::string(e.name), e.dt, e.shape_vector(), d.data(), d.size());
    }
    for (const auto& [k, v] : f.metadata()) w.set_metadata(k, k == key ? edit(v) : v);
    w.write(path);
}

// Rewrites tensor `name` of a checkpoint with element `at` set to `bad` (everything else kept).
void poison(const std::string& path, const std::string& name, std::size_t at, float bad) {
    const vlat::io::safetensors_view f = vlat::io::safetensors_view::load(path);
    vlat::io::safetensors_writer w;
    for (const auto& e : f.entries()) {
        const auto d = f.data(e.name);
        std::vector<std::byte> bytes(d.begin(), d.end());
        if (e.name == name) std::memcpy(bytes.data() + 4 * at, &bad, 4);
        w.add_raw(std::string(e.name), e.dt, e.shape_vector(), bytes.data(), bytes.size());
    }
    for (const auto& [k, v] : f.metadata()) w.set_metadata(k, v);
    w.write(path);
}

}  // namespace

TEST_CASE("trainer: resuming from a checkpoint with a NaN weight names the file and the tensor", "[train][trainer]") {
    temp_dir dir;
    auto cfg = config(dir.path);
    run_interrupted(cfg);
    const std::string ckpt = dir.path + "/checkpoint.safetensors";
    poison(ckpt, "w", 2, std::numeric_limits<float>::quiet_NaN());

    cfg.resume = true;
    quad m;
    const std::vector<float> w0(m.w.value.begin(), m.w.value.end());
    vlat::train::trainer<quad> t(m, cfg);
    REQUIRE_THROWS_WITH(t.run([](quad& mm, std::uint64_t, vlat::rng& r) { return quad_step(mm, r); }),
                        Contains(ckpt + ": checkpoint: 1 problem(s), nothing was changed:") && Contains("'w': element 2 of [4, 3] is NaN"));
    CHECK(t.step() == 0);
    CHECK(std::vector<float>(m.w.value.begin(), m.w.value.end()) == w0);

    // An Inf in the optimizer state is refused the same way.
    run_interrupted(config(dir.path));
    poison(ckpt, "optimizer.exp_avg_sq.w", 11, std::numeric_limits<float>::infinity());
    quad m2;
    vlat::train::trainer<quad> t2(m2, cfg);
    REQUIRE_THROWS_WITH(t2.run([](quad& mm, std::uint64_t, vlat::rng& r) { return quad_step(mm, r); }),
                        Contains(ckpt + ": checkpoint optimizer state: 1 problem(s)") &&
                            Contains("'optimizer.exp_avg_sq.w': element 11 of [4, 3] is +Inf"));
}

TEST_CASE("trainer: a resume with a different training config is refused, listing the keys", "[train][trainer]") {
    temp_dir dir;
    auto cfg = config(dir.path);
    run_interrupted(cfg);

    auto changed = cfg;
    changed.resume = true;
    changed.lr = 2e-2;
    changed.steps = 12;
    quad m;
    {
        vlat::train::trainer<quad> t(m, changed);
        REQUIRE_THROWS_WITH(t.run([](quad& mm, std::uint64_t, vlat::rng& r) { return quad_step(mm, r); }),
                            Contains(dir.path + "/checkpoint.safetensors: checkpoint: the training config differs from the saved one "
                                                "(key: saved vs now):\n  steps: 10 vs 12\n  lr: 0.01 vs 0.02\n"
                                                "set trainer_config::resume_accept_config to resume with the new values"));
        CHECK(t.step() == 0);
    }
    // Display-only fields may change.
    auto shown = cfg;
    shown.resume = true;
    shown.progress = true;
    {
        quad q;
        vlat::train::trainer<quad> t(q, shown);
        CHECK(t.load(dir.path + "/checkpoint.safetensors").config.is_object());
        CHECK(t.step() == 5);
    }
    // Accepted on purpose: the run continues with the new values and reports what changed.
    changed.resume_accept_config = true;
    vlat::train::trainer<quad> t(m, changed);
    const auto sum = t.run([](quad& mm, std::uint64_t, vlat::rng& r) { return quad_step(mm, r); });
    CHECK(sum.resumed);
    CHECK(sum.start_step == 5);
    CHECK(sum.steps == 12);
    CHECK(sum.config_changes == std::vector<std::string>{"steps: 10 vs 12", "lr: 0.01 vs 0.02"});
}

TEST_CASE("trainer: a second run on an out_dir another run holds is refused with the holder's pid", "[train][trainer]") {
    temp_dir dir;
    auto cfg = config(dir.path);
    cfg.checkpoint_every = 0;
    quad a;
    vlat::train::trainer<quad> ta(a, cfg);
    bool refused = false;
    std::string msg;
    ta.run([&](quad& mm, std::uint64_t s, vlat::rng& r) {
        if (s == 3) {  // while the first run holds the folder, a second one starts on it
            quad b;
            vlat::train::trainer<quad> tb(b, cfg);
            try {
                tb.run([](quad& m2, std::uint64_t, vlat::rng& r2) { return quad_step(m2, r2); });
            } catch (const vlat::error& e) {
                refused = true;
                msg = e.what();
            }
        }
        return quad_step(mm, r);
    });
    INFO(msg);
    CHECK(refused);
    CHECK_THAT(msg, Contains("trainer: out_dir " + dir.path + " is in use by another process (pid " + std::to_string(::getpid()) +
                             " holds the lock on " + dir.path + "/run.lock)"));
    // The first run's files are its own: one header and ten rows.
    const auto csv = vlat::io::read_file(dir.path + "/loss.csv");
    CHECK(std::count(csv.begin(), csv.end(), std::byte('\n')) == 11);
    // Released when run() returns.
    quad c;
    vlat::train::trainer<quad> tc(c, cfg);
    CHECK_NOTHROW(tc.run([](quad& m2, std::uint64_t, vlat::rng& r2) { return quad_step(m2, r2); }));
}

TEST_CASE("trainer: a damaged latest checkpoint falls back to the previous one kept beside it", "[train][trainer]") {
    temp_dir dir;
    auto cfg = config(dir.path);
    cfg.steps = 15;
    const std::string latest = dir.path + "/checkpoint.safetensors", prev = latest + ".prev";
    quad a;
    {
        vlat::train::trainer<quad> t(a, cfg);
        REQUIRE_THROWS_AS(t.run([](quad& mm, std::uint64_t s, vlat::rng& r) {
                              if (s == 12) throw interrupted("killed");
                              return quad_step(mm, r);
                          }),
                          interrupted);
    }
    // Checkpoints of steps 5 and 10: the latest and, beside it, the one it replaced.
    REQUIRE(vlat::io::safetensors_view::load(prev).metadata().at("vlat.trainer").find("\"step\":5") != std::string::npos);
    REQUIRE(vlat::io::safetensors_view::load(latest).metadata().at("vlat.trainer").find("\"step\":10") != std::string::npos);
    {
        const auto bytes = vlat::io::read_file(latest);
        vlat::io::atomic_write_file(latest, std::span<const std::byte>(bytes.data(), bytes.size() - 8));  // damaged: the data section ends early
    }
    cfg.resume = true;
    quad b;
    vlat::train::trainer<quad> t(b, cfg);
    const auto sum = t.run([](quad& mm, std::uint64_t, vlat::rng& r) { return quad_step(mm, r); });
    CHECK(sum.resumed);
    CHECK(sum.start_step == 5);
    CHECK(sum.resumed_from == prev);
    CHECK(sum.steps == 15);

    // The same run uninterrupted ends with the same weights.
    temp_dir straight;
    auto cs = config(straight.path);
    cs.steps = 15;
    quad c;
    vlat::train::trainer<quad> tc(c, cs);
    tc.run([](quad& mm, std::uint64_t, vlat::rng& r) { return quad_step(mm, r); });
    CHECK(std::memcmp(b.w.value.data(), c.w.value.data(), b.w.size() * sizeof(float)) == 0);

    // Without the previous file the damage is an error naming the latest.
    quad d;
    {
        const auto bytes = vlat::io::read_file(latest);
        vlat::io::atomic_write_file(latest, std::span<const std::byte>(bytes.data(), bytes.size() - 8));
    }
    std::filesystem::remove(prev);
    vlat::train::trainer<quad> td(d, cfg);
    REQUIRE_THROWS_WITH(td.run([](quad& mm, std::uint64_t, vlat::rng& r) { return quad_step(mm, r); }),
                        Contains(latest + ": safetensors: file truncated"));
}

TEST_CASE("trainer: a checkpoint without a stored config is compared on steps, seed and ema_decay", "[train][trainer]") {
    temp_dir dir;
    auto cfg = config(dir.path);
    run_interrupted(cfg);
    const std::string ckpt = dir.path + "/checkpoint.safetensors";
    // The trainer state as written before the config was stored: no "config" key.
    edit_metadata(ckpt, "vlat.trainer", [](const std::string& text) {
        vlat::io::json::value v = vlat::io::json::parse(text);
        vlat::io::json::value out = vlat::io::json::value::make_object();
        for (const auto& [k, x] : v.as_object())
            if (k != "config") out.set(k, x);
        return out.dump();
    });
    auto changed = cfg;
    changed.resume = true;
    changed.seed = 10;
    changed.lr = 5e-2;  // not in an old checkpoint: not compared
    quad m;
    vlat::train::trainer<quad> t(m, changed);
    REQUIRE_THROWS_WITH(t.load(ckpt), Contains("(key: saved vs now):\n  seed: 9 vs 10\nset trainer_config"));
    auto same = cfg;
    same.lr = 5e-2;
    vlat::train::trainer<quad> t2(m, same);
    CHECK(t2.load(ckpt).config.is_object());
    CHECK(t2.step() == 5);
}
