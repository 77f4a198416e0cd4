// The training loop: schedule, clipping and EMA wired through it; bitwise resume; the NaN guard;
// files in out_dir. Model: a GELU MLP 2 -> 16 -> 1 fitting y = sin(2 x1) x2 from a fixed set.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <limits>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/io/checkpoint.hpp"
#include "vlat/io/file.hpp"
#include "vlat/layers/mlp.hpp"
#include "vlat/train/losses.hpp"
#include "vlat/train/trainer.hpp"

namespace {

using net = vlat::mlp<2, 16, 1, vlat::gelu_tanh>;
constexpr std::size_t batch = 16;

struct problem {
    vlat::tensor<float, 2> x{256};
    vlat::tensor<float, 1> y{256};
    vlat::workspace ws;
    explicit problem(std::uint64_t seed = 7) {
        vlat::rng r(seed);
        for (std::size_t i = 0; i < x.rows(); ++i) {
            x(i, 0) = r.uniform(-1.f, 1.f);
            x(i, 1) = r.uniform(-1.f, 1.f);
            y(i, 0) = std::sin(2.f * x(i, 0)) * x(i, 1);
        }
    }
    // One minibatch drawn with the trainer's generator; an odd number of normal draws (input
    // noise), so the generator often holds a cached normal at the end of a step.
    float step(net& m, vlat::rng& r) {
        vlat::tensor<float, 2> xb(batch);
        vlat::tensor<float, 1> yb(batch), pred(batch), dpred(batch);
        for (std::size_t i = 0; i < batch; ++i) {
            const std::size_t k = r.below(x.rows());
            xb(i, 0) = x(k, 0) + 0.01f * r.normal();
            xb(i, 1) = x(k, 1);
            yb(i, 0) = y(k, 0);
        }
        (void)r.normal();
        ws.reset();
        net::cache c;
        m.forward(xb.view(), pred.view(), c, ws);
        const float loss = vlat::train::mse_loss(pred.view(), yb.view(), dpred.view());
        m.backward(c, dpred.view(), {}, ws);
        return loss;
    }
    double mse(const net& m) {
        ws.reset();
        net::cache c;
        vlat::tensor<float, 1> pred(x.rows());
        m.forward(x.view(), pred.view(), c, ws);
        return vlat::train::mse_loss(pred.view(), y.view());
    }
};

net make_net(std::uint64_t seed) {
    net m;
    vlat::rng r(seed);
    m.init(r);
    return m;
}

// A fresh directory under the system temp dir, removed at scope exit.
struct temp_dir {
    std::string path;
    temp_dir() {
        std::string t = (std::filesystem::temp_directory_path() / "vlat_trainer_XXXXXX").string();
        REQUIRE(::mkdtemp(t.data()) != nullptr);
        path = t;
    }
    ~temp_dir() {
        std::error_code ec;
        std::filesystem::remove_all(path, ec);
    }
};

std::vector<float> weights(net& m) {
    std::vector<float> w;
    m.visit_params([&](std::string_view, auto& p) { w.insert(w.end(), p.value.data(), p.value.data() + p.size()); });
    return w;
}

std::vector<std::byte> file_bytes(const std::string& p) { return vlat::io::read_file(p); }

vlat::train::trainer_config base_config(std::uint64_t steps) {
    vlat::train::trainer_config c;
    c.steps = steps;
    c.lr = 1e-2;
    c.warmup_steps = steps / 10;
    c.final_lr_frac = 0.1;
    c.weight_decay = 1e-4;
    c.clip_norm = 1.0;
    c.log_every = 10;
    c.progress = false;
    c.seed = 3;
    return c;
}

// A model with one parameter vector, for loop mechanics.
struct lin {
    vlat::param<float, 3> w;
    template <class F>
    void visit_params(F&& f) {
        f("w", w);
    }
};

struct interrupted : std::runtime_error {
    using std::runtime_error::runtime_error;
};

}  // namespace

TEST_CASE("trainer: loss falls on a tiny regression, schedule and EMA wired through the loop", "[train][trainer]") {
    problem pb;
    net m = make_net(1);
    const double before = pb.mse(m);
    temp_dir dir;
    auto cfg = base_config(300);
    cfg.ema_decay = 0.9;
    cfg.eval_every = 100;
    cfg.metrics = {"mse"};
    cfg.out_dir = dir.path;
    vlat::train::trainer<net> tr(m, cfg);
    std::vector<double> lrs;
    std::uint64_t evals = 0;
    const auto summary = tr.run(
        [&](net& mm, std::uint64_t s, vlat::rng& r) {
            CHECK(s == lrs.size());
            lrs.push_back(tr.schedule()(s));
            return pb.step(mm, r);
        },
        [&](const net& mm, std::uint64_t done) {
            ++evals;
            CHECK(done % 100 == 0);
            return std::map<std::string, double>{{"mse", pb.mse(mm)}};
        });
    CHECK(evals == 3);
    CHECK(summary.steps == 300);
    CHECK(summary.start_step == 0);
    CHECK_FALSE(summary.resumed);
    CHECK(std::isfinite(summary.final_loss));
    CHECK(summary.steps_per_s > 0);
    const double after = pb.mse(m);
    INFO("mse before " << before << ", after " << after);
    CHECK(after < 0.3 * before);
    REQUIRE(summary.best_metrics.count("mse"));
    CHECK(summary.best_metrics.at("mse") <= summary.last_metrics.at("mse"));

    // The model now holds the EMA weights: equal to the shadow, and the last eval (run with the
    // EMA weights swapped in) saw exactly these weights.
    const vlat::train::ema* e = tr.averager();
    REQUIRE(e != nullptr);
    std::size_t i = 0;
    bool same = true;
    m.visit_params([&](std::string_view, auto& p) {
        same = same && std::memcmp(p.value.data(), e->shadow(i++).data(), p.size() * sizeof(float)) == 0;
    });
    CHECK(same);
    CHECK(pb.mse(m) == summary.last_metrics.at("mse"));

    // CSV: a row every 10 steps; lr column = the schedule at the row's last step; warmup then decay.
    const auto t = vlat::train::read_csv(tr.csv_path());
    REQUIRE(t.header == std::vector<std::string>{"step", "loss", "lr", "grad_norm", "mse"});
    REQUIRE(t.rows.size() == 30);
    for (std::size_t k = 0; k < t.rows.size(); ++k) {
        const auto step = static_cast<std::uint64_t>(t.rows[k][0]);
        CHECK(step == 10 * (k + 1));
        CHECK(t.rows[k][2] == Approx(lrs[step - 1]).epsilon(1e-8));
        CHECK(std::isnan(t.rows[k][4]) == (step % 100 != 0));
    }
    CHECK(lrs[0] < lrs[29]);                       // warmup
    CHECK(lrs[30] == Approx(1e-2));                // peak at the end of warmup
    CHECK(lrs[299] == Approx(1e-3).epsilon(1e-2)); // cosine floor = lr * final_lr_frac
    // Early losses fall by far more than noise.
    CHECK(t.rows.back()[1] < 0.5 * t.rows.front()[1]);
    CHECK(std::filesystem::exists(tr.plot_path()));
    const auto bytes = file_bytes(tr.eval_plot_path());
    const std::string eval_svg(reinterpret_cast<const char*>(bytes.data()), bytes.size());
    const auto pts = eval_svg.find("class=\"data\"");
    REQUIRE(pts != std::string::npos);
    const auto open = eval_svg.find("points=\"", pts), close = eval_svg.find('"', open + 8);
    CHECK(std::count(eval_svg.begin() + long(open), eval_svg.begin() + long(close), ',') == 3);  // evals at 100, 200, 300
    CHECK(std::filesystem::exists(tr.checkpoint_path()));
}

TEST_CASE("trainer: equals the hand-written loop of optim, schedule, clipping and EMA bit for bit", "[train][trainer]") {
    problem pa, pb;
    net a = make_net(2), b = make_net(2);
    auto cfg = base_config(60);
    cfg.ema_decay = 0.9;
    cfg.ema_into_model = false;
    cfg.clip_norm = 0.05;  // small enough to clip on most steps
    vlat::train::trainer<net> tr(a, cfg);
    std::uint64_t clipped = 0;
    tr.run([&](net& m, std::uint64_t, vlat::rng& r) {
        const float loss = pa.step(m, r);
        clipped += vlat::train::grad_norm(m) > cfg.clip_norm;
        return loss;
    });
    CHECK(clipped > 30);

    vlat::train::adamw opt(b, {.lr = cfg.lr, .beta1 = cfg.beta1, .beta2 = cfg.beta2, .eps = cfg.eps, .weight_decay = cfg.weight_decay});
    const vlat::train::warmup_cosine_schedule sched(cfg.lr, *cfg.warmup_steps, cfg.steps, cfg.lr * cfg.final_lr_frac);
    vlat::train::ema avg(b, cfg.ema_decay);
    vlat::rng r(cfg.seed);
    for (std::uint64_t s = 0; s < cfg.steps; ++s) {
        vlat::train::zero_grad(b);
        (void)pb.step(b, r);
        vlat::train::detail::drop_spare_normal(r);
        vlat::train::clip_grad_norm(b, cfg.clip_norm);
        opt.set_lr(sched(s));
        opt.step(b);
        avg.update(b);
    }
    const auto wa = weights(a), wb = weights(b);
    REQUIRE(wa.size() == wb.size());
    CHECK(std::memcmp(wa.data(), wb.data(), wa.size() * sizeof(float)) == 0);
    for (std::size_t i = 0; i < 4; ++i)
        CHECK(std::memcmp(tr.averager()->shadow(i).data(), avg.shadow(i).data(), avg.shadow(i).size() * sizeof(float)) == 0);
}

TEST_CASE("trainer: gradient clipping scales the gradient the optimizer sees", "[train][trainer]") {
    // After run() the parameters still hold the last step's gradient as the optimizer used it.
    for (const double clip : {0.0, 0.5}) {
        lin m;
        auto cfg = base_config(3);
        cfg.warmup_steps = 0;
        cfg.clip_norm = clip;
        vlat::train::trainer<lin> tr(m, cfg);
        tr.run([&](lin& mm, std::uint64_t, vlat::rng&) {
            CHECK(vlat::train::grad_norm(mm) == 0);  // zeroed before every step
            for (int k = 0; k < 3; ++k) mm.w.grad[k] += 100.f;
            return 1.f;
        });
        CHECK(vlat::train::grad_norm(m) == Approx(clip > 0 ? clip : 100 * std::sqrt(3.0)).epsilon(1e-5));
    }
}

TEST_CASE("trainer: a resumed run is bitwise identical to an uninterrupted one", "[train][trainer]") {
    constexpr std::uint64_t k = 39;  // odd: the generator holds a cached normal after an odd step count
    temp_dir straight_dir, resumed_dir;
    auto cfg = base_config(2 * k);
    cfg.ema_decay = 0.95;
    cfg.checkpoint_every = 13;
    cfg.log_every = 7;  // rows that do not fall on checkpoint steps
    cfg.metrics = {"mse"};
    cfg.eval_every = 30;

    problem pa;
    net a = make_net(11);
    cfg.out_dir = straight_dir.path;
    vlat::train::trainer<net> ta(a, cfg);
    const auto sa = ta.run([&](net& m, std::uint64_t, vlat::rng& r) { return pa.step(m, r); },
                           [&](const net& m) { return std::map<std::string, double>{{"mse", pa.mse(m)}}; });

    // Interrupted at step k (the checkpoint of step k is on disk), a run of a differently
    // initialised model with a fresh trainer resumes from it.
    problem pb;
    cfg.out_dir = resumed_dir.path;
    {
        net b = make_net(11);
        vlat::train::trainer<net> tb(b, cfg);
        REQUIRE_THROWS_AS(tb.run(
                              [&](net& m, std::uint64_t s, vlat::rng& r) {
                                  if (s == k) throw interrupted("killed");
                                  return pb.step(m, r);
                              },
                              [&](const net& m) { return std::map<std::string, double>{{"mse", pb.mse(m)}}; }),
                          interrupted);
    }
    net c = make_net(99);
    cfg.resume = true;
    vlat::train::trainer<net> tc(c, cfg);
    const auto sc = tc.run([&](net& m, std::uint64_t s, vlat::rng& r) {
                               CHECK(s >= k);
                               return pb.step(m, r);
                           },
                           [&](const net& m) { return std::map<std::string, double>{{"mse", pb.mse(m)}}; });
    CHECK(sc.resumed);
    CHECK(sc.start_step == k);
    CHECK(sc.steps == 2 * k);

    const auto wa = weights(a), wc = weights(c);
    REQUIRE(wa.size() == wc.size());
    CHECK(std::memcmp(wa.data(), wc.data(), wa.size() * sizeof(float)) == 0);
    CHECK(sa.final_loss == sc.final_loss);
    CHECK(sa.best_metrics == sc.best_metrics);
    // The whole training state and the log agree byte for byte.
    CHECK(file_bytes(ta.checkpoint_path()) == file_bytes(tc.checkpoint_path()));
    CHECK(file_bytes(ta.csv_path()) == file_bytes(tc.csv_path()));

    // A different seed gives different weights (the comparison above can fail).
    problem pd;
    net d = make_net(11);
    auto cfg2 = cfg;
    cfg2.resume = false;
    cfg2.out_dir.clear();
    cfg2.seed = 4;
    vlat::train::trainer<net> td(d, cfg2);
    td.run([&](net& m, std::uint64_t, vlat::rng& r) { return pd.step(m, r); });
    const auto wd = weights(d);
    CHECK(std::memcmp(wa.data(), wd.data(), wa.size() * sizeof(float)) != 0);
}

TEST_CASE("trainer: a non-finite gradient stops the run, names step and parameter, keeps the checkpoint", "[train][trainer]") {
    temp_dir dir;
    problem pb;
    net m = make_net(5);
    auto cfg = base_config(20);
    cfg.checkpoint_every = 5;
    cfg.ema_decay = 0.9;
    cfg.out_dir = dir.path;
    vlat::train::trainer<net> tr(m, cfg);
    std::vector<std::byte> at_step_10;
    std::string msg;
    try {
        tr.run([&](net& mm, std::uint64_t s, vlat::rng& r) {
            if (s == 10) at_step_10 = file_bytes(tr.checkpoint_path());
            const float loss = pb.step(mm, r);
            if (s == 12) mm.fc2.weight.grad[3] = std::numeric_limits<float>::infinity();
            return loss;
        });
    } catch (const vlat::error& e) {
        msg = e.what();
    }
    INFO(msg);
    CHECK(msg.find("step 12") != std::string::npos);
    CHECK(msg.find("'fc2.weight'") != std::string::npos);
    CHECK(msg.find("element 3") != std::string::npos);
    CHECK(msg.find("step 10") != std::string::npos);  // the last checkpoint it kept
    CHECK(tr.step() == 12);
    REQUIRE_FALSE(at_step_10.empty());
    CHECK(file_bytes(tr.checkpoint_path()) == at_step_10);

    // The kept checkpoint loads, into a fresh trainer and through io::load_checkpoint.
    net fresh = make_net(6);
    vlat::train::trainer<net> t2(fresh, cfg);
    t2.load(tr.checkpoint_path());
    CHECK(t2.step() == 10);
    net plain = make_net(6);
    vlat::io::load_options lo;
    lo.ignore_prefixes = {"ema."};
    vlat::io::load_checkpoint(tr.checkpoint_path(), plain, lo);
    CHECK(weights(plain) == weights(fresh));
    net averaged = make_net(6);
    vlat::train::load_trained_weights(tr.checkpoint_path(), averaged);
    CHECK(weights(averaged) != weights(fresh));
    // The CSV stops at the last row written before the failure.
    const auto t = vlat::train::read_csv(tr.csv_path());
    CHECK(t.rows.back()[0] == 10);
}

TEST_CASE("trainer: a non-finite loss stops the run before the update", "[train][trainer]") {
    lin m;
    m.w.value[0] = 1;
    m.w.value[1] = 2;
    auto cfg = base_config(10);
    vlat::train::trainer<lin> tr(m, cfg);
    std::vector<float> before;
    std::string msg;
    try {
        tr.run([&](lin& mm, std::uint64_t s, vlat::rng&) {
            mm.w.grad[0] = 1;
            if (s == 3) {
                before = {mm.w.value[0], mm.w.value[1]};
                return std::numeric_limits<float>::quiet_NaN();
            }
            return 1.f;
        });
    } catch (const vlat::error& e) {
        msg = e.what();
    }
    INFO(msg);
    CHECK(msg.find("step 3: non-finite loss") != std::string::npos);
    REQUIRE(before.size() == 2);
    CHECK(m.w.value[0] == before[0]);
    CHECK(m.w.value[1] == before[1]);
}

TEST_CASE("trainer: resume validates the checkpoint before changing anything", "[train][trainer]") {
    temp_dir dir;
    problem pb;
    net m = make_net(5);
    auto cfg = base_config(10);
    cfg.out_dir = dir.path;
    {
        vlat::train::trainer<net> tr(m, cfg);
        tr.run([&](net& mm, std::uint64_t, vlat::rng& r) { return pb.step(mm, r); });
    }
    // A trainer with EMA on expects an EMA shadow the file does not have.
    net other = make_net(8);
    const auto w0 = weights(other);
    auto cfg2 = cfg;
    cfg2.ema_decay = 0.9;
    vlat::train::trainer<net> t2(other, cfg2);
    std::string msg;
    try {
        t2.load(dir.path + "/checkpoint.safetensors");
    } catch (const vlat::error& e) {
        msg = e.what();
    }
    INFO(msg);
    CHECK(msg.find("ema.fc1.weight") != std::string::npos);
    CHECK(weights(other) == w0);
    CHECK(t2.step() == 0);
    // Fewer configured steps than the checkpoint has done is an error too.
    auto cfg3 = cfg;
    cfg3.steps = 5;
    cfg3.warmup_steps = 0;
    vlat::train::trainer<net> t3(other, cfg3);
    CHECK_THROWS_WITH(t3.load(dir.path + "/checkpoint.safetensors"), Catch::Contains("past the configured 5 steps"));
    CHECK(weights(other) == w0);
}

TEST_CASE("trainer: eval metrics must be declared; meta is stored with the checkpoint", "[train][trainer]") {
    temp_dir dir;
    problem pb;
    net m = make_net(5);
    auto cfg = base_config(4);
    cfg.warmup_steps = 0;
    cfg.out_dir = dir.path;
    cfg.metrics = {"mse"};
    vlat::train::trainer<net> tr(m, cfg);
    tr.run([&](net& mm, std::uint64_t, vlat::rng& r) { return pb.step(mm, r); },
           [&](const net& mm) { return std::map<std::string, double>{{"mse", pb.mse(mm)}}; },
           [] {
               vlat::io::checkpoint_meta meta;
               meta.config.set("hidden", vlat::io::json::value::make_number(std::uint64_t(16)));
               meta.extra["note"] = "regression";
               return meta;
           });
    net back = make_net(1);
    const auto meta = vlat::train::load_trained_weights(tr.checkpoint_path(), back);
    CHECK(meta.config.at("hidden").as_u64() == 16);
    CHECK(meta.extra.at("note") == "regression");
    CHECK(weights(back) == weights(m));

    net m2 = make_net(5);
    auto cfg2 = cfg;
    cfg2.out_dir.clear();
    vlat::train::trainer<net> t2(m2, cfg2);
    CHECK_THROWS_WITH(t2.run([&](net& mm, std::uint64_t, vlat::rng& r) { return pb.step(mm, r); },
                             [&](const net& mm) { return std::map<std::string, double>{{"rmse", std::sqrt(pb.mse(mm))}}; }),
                      Catch::Contains("'rmse', which is not declared"));
}

TEST_CASE("trainer: a non-finite weight is never checkpointed", "[train][trainer]") {
    temp_dir dir;
    lin m;
    auto cfg = base_config(10);
    cfg.checkpoint_every = 5;
    cfg.out_dir = dir.path;
    vlat::train::trainer<lin> tr(m, cfg);
    std::vector<std::byte> at_step_5;
    CHECK_THROWS_WITH(tr.run([&](lin& mm, std::uint64_t s, vlat::rng&) {
        if (s == 5) at_step_5 = file_bytes(tr.checkpoint_path());
        if (s == 7) mm.w.value[1] = std::numeric_limits<float>::infinity();  // gradients stay finite
        mm.w.grad[0] = 1;
        return 1.f;
    }),
                      Catch::Contains("step 9: weight 'w' (element 1) is non-finite after the update; checkpoint not written; "
                                      "the last checkpoint (step 5"));
    REQUIRE_FALSE(at_step_5.empty());
    CHECK(file_bytes(tr.checkpoint_path()) == at_step_5);
}
