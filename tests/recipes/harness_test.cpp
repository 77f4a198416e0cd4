// recipes harness: the Student-t table against closed forms and the t density, the seed-level
// interval against hand-computed numbers, json_equal, and run_store / run_jobs_resumable: round
// trip, a changed config and corrupt files treated as missing, an interrupted call resumed to the
// results of an uninterrupted one, bad keys refused by name.
#include <atomic>
#include <catch2/catch.hpp>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <unistd.h>

#include "vlat/core/rng.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/recipes/harness.hpp"

namespace {

using vlat::io::json::value;
namespace fs = std::filesystem;
using Catch::Matchers::Contains;

// A directory of its own under the system temporary directory, removed with everything in it.
struct temp_dir {
    fs::path path;
    temp_dir() {
        static std::atomic<int> counter{0};
        const auto stamp = std::chrono::steady_clock::now().time_since_epoch().count();
        path = fs::temp_directory_path() /
               ("vlat_harness_test_" + std::to_string(::getpid()) + "_" + std::to_string(counter.fetch_add(1)) + "_" + std::to_string(stamp));
        fs::create_directories(path);
    }
    ~temp_dir() {
        std::error_code ec;
        fs::remove_all(path, ec);
    }
    std::string str() const { return path.string(); }
};

value config(double lr, std::uint64_t steps) {
    value c = value::make_object();
    c.set("lr", value::make_number(lr));
    c.set("steps", value::make_number(steps));
    c.set("suite", value::make_string("libero_spatial"));
    return c;
}

// A deterministic result for run i.
value result_of(std::size_t i) {
    vlat::rng r(100 + i);
    double s = 0;
    for (int k = 0; k < 1000; ++k) s += r.uniform();
    value v = value::make_object();
    v.set("index", value::make_number(std::uint64_t(i)));
    v.set("sum", value::make_number(s));
    return v;
}

std::string key_of(std::size_t i) { return "variant_seed" + std::to_string(i); }

void write_text(const std::string& path, const std::string& text) {
    std::ofstream f(path, std::ios::binary | std::ios::trunc);
    f << text;
}

// The two-sided 95% t quantile's defining property, P(|T| <= t) = 0.95, by Simpson's rule on the
// density of Student's t with df degrees of freedom.
double t_central_mass(double t, double df) {
    const double c = std::exp(std::lgamma((df + 1) / 2) - std::lgamma(df / 2)) / std::sqrt(df * M_PI);
    auto f = [&](double x) { return c * std::pow(1 + x * x / df, -(df + 1) / 2); };
    const int m = 4000;  // even
    const double h = t / m;
    double s = f(0) + f(t);
    for (int k = 1; k < m; ++k) s += (k % 2 ? 4 : 2) * f(k * h);
    return 2 * s * h / 3;
}

}  // namespace

TEST_CASE("harness: t975 matches closed forms and the t distribution", "[recipes]") {
    using vlat::recipes::t975;
    // df 1 (Cauchy): tan(pi (0.975 - 1/2)); df 2: (2p - 1) / sqrt(2 p (1 - p)), p = 0.975.
    CHECK(t975(1) == Approx(std::tan(M_PI * 0.475)).margin(5e-4));  // 12.7062
    CHECK(t975(2) == Approx(0.95 / std::sqrt(2 * 0.975 * 0.025)).margin(5e-4));  // 4.3027
    CHECK(t975(10) == 2.228);
    CHECK(t975(30) == 2.042);
    CHECK(t975(31) == 1.96);
    CHECK(t975(1000) == 1.96);
    REQUIRE_THROWS(t975(0));
    // Every entry: the published 3 decimals are within half a unit of the last decimal of the
    // quantile, so the central mass at the table value is 0.95 within 2 density(t) x 0.0005 (5%
    // added for the density's slope over that half unit; the quadrature error at 4000 intervals
    // is below 1e-9). A last digit off by one falls outside that bound.
    for (std::size_t df = 1; df <= 30; ++df) {
        const double t = t975(df), nu = double(df);
        const double density = std::exp(std::lgamma((nu + 1) / 2) - std::lgamma(nu / 2)) / std::sqrt(nu * M_PI) *
                               std::pow(1 + t * t / nu, -(nu + 1) / 2);
        INFO("df " << df << ", t " << t);
        CHECK(std::abs(t_central_mass(t, nu) - 0.95) <= 1.05 * 2 * density * 0.0005 + 1e-9);
    }
}

TEST_CASE("harness: seed-level mean and t interval", "[recipes]") {
    using vlat::recipes::pooled_rate;
    // Three seeds at 80%, 90%, 85% of 20 episodes each: mean 0.85, sd 0.05,
    // half width 4.303 x 0.05 / sqrt(3) = 0.124217.
    pooled_rate pr;
    pr.add({16, 20, 0});
    pr.add({18, 20, 0});
    pr.add({17, 20, 0});
    CHECK(pr.seed_mean() == Approx(0.85));
    const auto [lo, hi] = pr.seed_t95();
    CHECK(lo == Approx(0.85 - 0.124217).margin(1e-6));
    CHECK(hi == Approx(0.85 + 0.124217).margin(1e-6));
    CHECK(pr.seed_cell() == "85.0% \u00b1 12.4 (t95, 3 seeds)");
    // The pooled fields are unchanged: the cell is the Wilson cell of 51 / 60.
    CHECK(pr.cell() == vlat::sim::format_rate({51, 60, 0}));
    const value j = pr.to_json();
    CHECK(j.at("success_rate").as_double() == Approx(0.85));
    CHECK(j.at("wilson95").size() == 2);
    CHECK(j.at("successes").as_u64() == 51);
    CHECK(j.at("episodes").as_u64() == 60);
    CHECK(j.at("per_seed").size() == 3);
    CHECK(j.at("seed_mean").as_double() == Approx(0.85));
    CHECK(j.at("seed_t95").as_array()[0].as_double() == Approx(lo));
    CHECK(j.at("seed_t95").as_array()[1].as_double() == Approx(hi));

    // Two seeds at 50% and 70%: mean 0.6, sd 0.141421, half 12.706 x 0.141421 / sqrt(2) = 1.2706;
    // the interval is not clipped to [0, 1].
    const std::vector<double> two = {0.5, 0.7};
    const auto [lo2, hi2] = vlat::recipes::mean_t95(two);
    CHECK(lo2 == Approx(0.6 - 1.2706).margin(1e-9));
    CHECK(hi2 == Approx(0.6 + 1.2706).margin(1e-9));

    // One seed: the interval is undefined (NaN, null in JSON, "n/a" in the cell).
    pooled_rate one;
    one.add({9, 10, 0});
    CHECK(one.seed_mean() == Approx(0.9));
    CHECK(std::isnan(one.seed_t95().first));
    CHECK(std::isnan(one.seed_t95().second));
    CHECK(one.seed_cell() == "90.0% \u00b1 n/a (1 seed)");
    CHECK(one.to_json().at("seed_t95").is_null());
    CHECK(one.to_json().at("seed_mean").as_double() == Approx(0.9));
    pooled_rate none;
    CHECK(none.seed_cell() == "n/a");
    CHECK(none.to_json().at("seed_mean").is_null());
    // The output parses back (no NaN was written).
    CHECK(vlat::io::json::parse(one.to_json().dump()).at("seed_t95").is_null());
}

TEST_CASE("harness: json_equal and format_duration", "[recipes]") {
    using vlat::io::json::parse;
    using vlat::recipes::json_equal;
    CHECK(json_equal(parse(R"({"a":1,"b":[1,2,{"c":null}]})"), parse(R"({"b":[1,2,{"c":null}],"a":1.0})")));
    CHECK(json_equal(config(1e-3, 300), parse(config(1e-3, 300).dump())));
    CHECK_FALSE(json_equal(parse(R"({"a":1})"), parse(R"({"a":2})")));
    CHECK_FALSE(json_equal(parse(R"({"a":1})"), parse(R"({"a":1,"b":1})")));
    CHECK_FALSE(json_equal(parse(R"([1,2])"), parse(R"([2,1])")));
    CHECK_FALSE(json_equal(parse(R"("1")"), parse(R"(1)")));
    CHECK_FALSE(json_equal(parse(R"(true)"), parse(R"(false)")));
    CHECK(vlat::recipes::format_duration(41.2) == "41 s");
    CHECK(vlat::recipes::format_duration(123) == "2 min 3 s");
    CHECK(vlat::recipes::format_duration(3900) == "1 h 5 min");
}

TEST_CASE("harness: run_store round trip; a changed config invalidates", "[recipes]") {
    temp_dir tmp;
    std::vector<std::string> notes;
    auto note = [&](const std::string& m) { notes.push_back(m); };
    vlat::recipes::run_store store(tmp.str(), config(1e-3, 300), note);
    REQUIRE(store.runs_dir() == tmp.str() + "/runs");
    REQUIRE(!store.load("flow_seed1"));
    REQUIRE(notes.empty());  // absent is not worth a note
    store.save("flow_seed1", result_of(1));
    REQUIRE(fs::exists(tmp.path / "runs" / "flow_seed1.json"));
    const auto back = store.load("flow_seed1");
    REQUIRE(back);
    CHECK(back->dump() == result_of(1).dump());
    CHECK(vlat::recipes::json_equal(*back, result_of(1)));
    // The file holds the config and the key beside the result.
    const auto doc = vlat::io::json::parse(
        [&] { std::ifstream f(tmp.path / "runs" / "flow_seed1.json"); return std::string(std::istreambuf_iterator<char>(f), {}); }());
    CHECK(vlat::recipes::json_equal(doc.at("config"), config(1e-3, 300)));
    CHECK(doc.at("key").as_string() == "flow_seed1");
    // The same config built again (members in another order) still matches.
    value reordered = value::make_object();
    reordered.set("suite", value::make_string("libero_spatial"));
    reordered.set("steps", value::make_number(std::uint64_t(300)));
    reordered.set("lr", value::make_number(1e-3));
    CHECK(vlat::recipes::run_store(tmp.str(), reordered, note).load("flow_seed1"));
    REQUIRE(notes.empty());

    // Another lr and step count: not loaded, one note naming the file and the two members.
    vlat::recipes::run_store changed(tmp.str(), config(3e-4, 500), note);
    CHECK(!changed.load("flow_seed1"));
    CHECK(!changed.load("flow_seed1"));
    REQUIRE(notes.size() == 1);
    CHECK_THAT(notes[0], Contains(store.path_of("flow_seed1")) && Contains("differs in lr, steps"));
    // Saving under the new config replaces the run; the old config no longer matches it.
    changed.save("flow_seed1", result_of(2));
    CHECK(changed.load("flow_seed1")->dump() == result_of(2).dump());
    CHECK(!store.load("flow_seed1"));
}

TEST_CASE("harness: a corrupt stored run is reported, treated as missing and overwritten", "[recipes]") {
    vlat::kernels::set_default_threads(1);
    temp_dir tmp;
    std::vector<std::string> notes;
    vlat::recipes::run_store store(tmp.str(), config(1e-3, 300), [&](const std::string& m) { notes.push_back(m); });
    const std::size_t n = 4;
    for (std::size_t i = 0; i < n; ++i) store.save(key_of(i), result_of(i));
    const std::string full = [&] { std::ifstream f(store.path_of(key_of(0))); return std::string(std::istreambuf_iterator<char>(f), {}); }();
    write_text(store.path_of(key_of(0)), full.substr(0, full.size() / 2));  // truncated mid-write
    write_text(store.path_of(key_of(1)), std::string("\x89\xff\x00garbage\x01", 11));
    write_text(store.path_of(key_of(2)), R"({"config":{},"result":1})");  // JSON, but not a stored run
    for (std::size_t i = 0; i < 3; ++i) {
        INFO("index " << i);
        CHECK(!store.load(key_of(i)));
    }
    CHECK(store.load(key_of(3)));
    REQUIRE(notes.size() == 3);
    for (std::size_t i = 0; i < 3; ++i) {
        CHECK_THAT(notes[i], Contains(store.path_of(key_of(i))) && Contains("unreadable"));
    }

    std::vector<int> calls(n, 0);
    const auto got = vlat::recipes::run_jobs_resumable(
        n, 1, key_of, store,
        [&](std::size_t i) {
            ++calls[i];
            return result_of(i);
        },
        {.progress = false});
    CHECK(calls == std::vector<int>{1, 1, 1, 0});
    for (std::size_t i = 0; i < n; ++i) {
        INFO("index " << i);
        CHECK(got[i].dump() == result_of(i).dump());
        REQUIRE(store.load(key_of(i)));  // overwritten with a good file
    }
}

TEST_CASE("harness: an interrupted run_jobs_resumable resumes to the uninterrupted results", "[recipes]") {
    vlat::kernels::set_default_threads(1);
    const std::size_t n = 6;
    temp_dir tmp_fresh, tmp;
    // The uninterrupted reference, on a store of its own.
    const vlat::recipes::run_store ref_store(tmp_fresh.str(), config(1e-3, 300));
    const auto reference = vlat::recipes::run_jobs_resumable(n, 1, key_of, ref_store, result_of, {.progress = false});
    REQUIRE(reference.size() == n);

    // Killed after the first finished run: index 0 completes, index 1 throws.
    const vlat::recipes::run_store store(tmp.str(), config(1e-3, 300));
    std::vector<std::atomic<int>> calls(n);
    std::atomic<int> finished{0};
    auto killed = [&](std::size_t i) {
        calls[i].fetch_add(1);
        if (finished.load() >= 1) throw std::runtime_error("killed");
        finished.fetch_add(1);
        return result_of(i);
    };
    REQUIRE_THROWS_WITH(vlat::recipes::run_jobs_resumable(n, 1, key_of, store, killed, {.progress = false}), "killed");
    REQUIRE(calls[0].load() == 1);
    REQUIRE(fs::exists(store.path_of(key_of(0))));
    for (std::size_t i = 1; i < n; ++i) REQUIRE(!fs::exists(store.path_of(key_of(i))));

    // The second call computes only the missing indices, here on two jobs.
    for (auto& c : calls) c.store(0);
    const auto resumed = vlat::recipes::run_jobs_resumable(
        n, 2, key_of, store,
        [&](std::size_t i) {
            calls[i].fetch_add(1);
            return result_of(i);
        },
        {.progress = false});
    REQUIRE(calls[0].load() == 0);
    for (std::size_t i = 1; i < n; ++i) REQUIRE(calls[i].load() == 1);
    for (std::size_t i = 0; i < n; ++i) {
        INFO("index " << i);
        CHECK(resumed[i].dump() == reference[i].dump());
    }

    // A third call computes nothing; fresh computes everything again.
    for (auto& c : calls) c.store(0);
    auto counted = [&](std::size_t i) {
        calls[i].fetch_add(1);
        return result_of(i);
    };
    const auto again = vlat::recipes::run_jobs_resumable(n, 1, key_of, store, counted, {.progress = false});
    for (std::size_t i = 0; i < n; ++i) CHECK(calls[i].load() == 0);
    const auto fresh = vlat::recipes::run_jobs_resumable(n, 1, key_of, store, counted, {.fresh = true, .progress = false});
    for (std::size_t i = 0; i < n; ++i) {
        CHECK(calls[i].load() == 1);
        CHECK(again[i].dump() == reference[i].dump());
        CHECK(fresh[i].dump() == reference[i].dump());
    }
}

TEST_CASE("harness: bad run keys are refused by name", "[recipes]") {
    temp_dir tmp;
    const vlat::recipes::run_store store(tmp.str(), config(1e-3, 300));
    REQUIRE_THROWS_WITH(store.save("", result_of(0)), Contains("empty run key"));
    REQUIRE_THROWS_WITH(store.save("flow/seed1", result_of(0)), Contains("'flow/seed1'") && Contains("'/'"));
    REQUIRE_THROWS_WITH(store.load("../escape"), Contains("'../escape'"));
    REQUIRE_THROWS_WITH(store.load(".."), Contains("'..'") && Contains("contains '..'"));
    REQUIRE_THROWS_WITH(store.load("a\nb"), Contains("control character"));
    REQUIRE_THROWS_WITH(vlat::recipes::run_jobs_resumable(
                            2, 1, [](std::size_t) { return std::string("same"); }, store, result_of, {.progress = false}),
                        Contains("'same'") && Contains("two indices"));
    REQUIRE_THROWS_WITH(vlat::recipes::run_jobs_resumable(
                            2, 1, [](std::size_t i) { return i ? std::string("x/y") : std::string("ok"); }, store, result_of,
                            {.progress = false}),
                        Contains("'x/y'"));
    // Nothing was written for the refused keys.
    CHECK(fs::is_empty(tmp.path / "runs"));
}

TEST_CASE("harness: a stored result the caller cannot use (validate throws) is computed again", "[recipes]") {
    vlat::kernels::set_default_threads(1);
    temp_dir tmp;
    vlat::recipes::run_store store(tmp.str(), config(1e-3, 300), [](const std::string&) {});
    const std::size_t n = 3;
    for (std::size_t i = 0; i < n; ++i) store.save(key_of(i), result_of(i));
    value broken = value::make_object();  // valid JSON under the right config, but no "sum"
    broken.set("index", value::make_number(std::uint64_t(1)));
    store.save(key_of(1), broken);
    std::vector<int> calls(n, 0);
    const auto got = vlat::recipes::run_jobs_resumable(
        n, 1, key_of, store,
        [&](std::size_t i) {
            ++calls[i];
            return result_of(i);
        },
        {.progress = false, .validate = [](const value& v) { (void)v.at("sum").as_double(); }});
    CHECK(calls == std::vector<int>{0, 1, 0});
    for (std::size_t i = 0; i < n; ++i) {
        INFO("index " << i);
        CHECK(got[i].dump() == result_of(i).dump());
    }
    REQUIRE(store.load(key_of(1)));
    CHECK(store.load(key_of(1))->dump() == result_of(1).dump());
}
