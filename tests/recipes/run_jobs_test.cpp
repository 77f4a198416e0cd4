// recipes::run_jobs: every index runs exactly once whatever the job count, results land in their
// own slots, the first exception comes back to the caller, and more than one job refuses a
// multi-threaded kernel pool.
#include <atomic>
#include <catch2/catch.hpp>
#include <stdexcept>
#include <vector>

#include "vlat/core/rng.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/recipes/harness.hpp"

namespace {

// A deterministic per-index computation long enough for the threads to overlap.
double work(std::size_t i) {
    vlat::rng r(1000 + i);
    double s = 0;
    for (int k = 0; k < 20000; ++k) s += r.uniform();
    return s;
}

}  // namespace

TEST_CASE("run_jobs: each index once, the same results at any job count", "[recipes]") {
    vlat::kernels::set_default_threads(1);
    const std::size_t n = 37;
    std::vector<double> one(n, -1), two(n, -1), many(n, -1);
    std::vector<std::atomic<int>> calls(n);
    vlat::recipes::run_jobs(n, 1, [&](std::size_t i) { one[i] = work(i); });
    vlat::recipes::run_jobs(n, 2, [&](std::size_t i) {
        calls[i].fetch_add(1);
        two[i] = work(i);
    });
    vlat::recipes::run_jobs(n, 64, [&](std::size_t i) { many[i] = work(i); });
    for (std::size_t i = 0; i < n; ++i) {
        INFO("index " << i);
        REQUIRE(calls[i].load() == 1);
        REQUIRE(one[i] == work(i));
        REQUIRE(two[i] == one[i]);
        REQUIRE(many[i] == one[i]);
    }
    int none = 0;
    vlat::recipes::run_jobs(0, 2, [&](std::size_t) { ++none; });
    REQUIRE(none == 0);
}

TEST_CASE("run_jobs: an exception reaches the caller and stops new calls", "[recipes]") {
    vlat::kernels::set_default_threads(1);
    auto failing = [](std::atomic<int>& started) {
        return [&started](std::size_t i) {
            started.fetch_add(1);
            if (i == 3) throw std::runtime_error("job 3 failed");
        };
    };
    std::atomic<int> serial{0}, parallel{0};
    // One job: indices run in order, so exactly 0..3 start.
    REQUIRE_THROWS_WITH(vlat::recipes::run_jobs(1000, 1, failing(serial)), "job 3 failed");
    REQUIRE(serial.load() == 4);
    // Two jobs: the other thread may have claimed any number of indices before index 3 ran (it
    // can be descheduled after claiming it), so only the rethrow is certain.
    REQUIRE_THROWS_WITH(vlat::recipes::run_jobs(1000, 2, failing(parallel)), "job 3 failed");
    REQUIRE(parallel.load() >= 4);
}

TEST_CASE("run_jobs: more than one job needs a one-thread kernel pool", "[recipes]") {
    vlat::kernels::set_default_threads(2);
    REQUIRE_THROWS_WITH(vlat::recipes::run_jobs(4, 2, [](std::size_t) {}), Catch::Contains("default pool at 1 thread"));
    int ran = 0;
    vlat::recipes::run_jobs(4, 1, [&](std::size_t) { ++ran; });  // one job may use any pool
    REQUIRE(ran == 4);
    vlat::kernels::set_default_threads(1);
    REQUIRE_THROWS_WITH(vlat::recipes::run_jobs(4, 0, [](std::size_t) {}), Catch::Contains("jobs must be >= 1"));
}
