// vlat/kernels/thread_pool.hpp -- a small persistent std::thread pool for the compute kernels.
//
// thread_pool p(n): n - 1 workers plus the calling thread. p.run(tasks, f) calls f(t) once for
// every t in [0, tasks) and returns when all have finished; the caller executes tasks too.
// Kernels give each task a disjoint part of the output, so results never depend on which
// thread ran which task. A run() issued while the pool is busy (a second user thread, or a
// kernel called from inside a task) executes serially on its caller instead of waiting.
// default_thread_pool() is the process-wide pool the kernels use unless given one; it starts
// with 1 thread and set_default_threads(n) resizes it.
#pragma once

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <functional>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/kernels/arch/cpu_relax.hpp"

namespace vlat::kernels {

// A kernel call of fewer multiply-adds than this stays on the caller (GEMM, attention): below
// it a task is shorter than the hand-off to a worker.
inline constexpr std::size_t parallel_min_macs = std::size_t(1) << 16;

class thread_pool {
public:
    // How long an idle worker, and a caller waiting for the last task, poll before sleeping on a
    // condition variable: kernels issue runs a few microseconds apart (a batch-1 policy chunk
    // makes ~150 GEMM calls in a few milliseconds), and a futex wake-up costs tens of
    // microseconds on a VM. The first spin_tight of it is a pause loop (a task is claimed within
    // a fraction of a microsecond); after that every round yields the CPU, so a runnable thread
    // is not kept off the core.
    static constexpr std::chrono::microseconds spin_tight{20}, spin_window{200};

    explicit thread_pool(std::size_t threads = 1) {
        VLAT_CHECK(threads >= 1 && threads <= 1024, "thread_pool: thread count " << threads << " not in [1, 1024]");
        workers_.reserve(threads - 1);
        for (std::size_t i = 1; i < threads; ++i) workers_.emplace_back([this] { worker_loop(); });
    }
    thread_pool(const thread_pool&) = delete;
    thread_pool& operator=(const thread_pool&) = delete;
    ~thread_pool() {
        {
            std::lock_guard<std::mutex> lk(m_);
            stop_.store(true, std::memory_order_release);
        }
        cv_.notify_all();
        for (auto& w : workers_) w.join();
    }

    std::size_t size() const noexcept { return workers_.size() + 1; }

    template <class F>
    void run(std::size_t tasks, F&& f) {
        if (tasks == 0) return;
        std::unique_lock<std::mutex> busy(run_m_, std::try_to_lock);
        if (tasks == 1 || workers_.empty() || !busy.owns_lock()) {
            for (std::size_t t = 0; t < tasks; ++t) f(t);
            return;
        }
        std::function<void(std::size_t)> job(std::ref(f));
        {
            std::lock_guard<std::mutex> lk(m_);
            job_ = &job;
            tasks_ = tasks;
            next_.store(0, std::memory_order_relaxed);
            pending_.store(tasks, std::memory_order_relaxed);
            generation_.fetch_add(1, std::memory_order_release);
        }
        cv_.notify_all();
        drain();
        const auto finished = [this] {
            return pending_.load(std::memory_order_acquire) == 0 && active_.load(std::memory_order_acquire) == 0;
        };
        poll(finished);
        std::unique_lock<std::mutex> lk(m_);
        done_cv_.wait(lk, finished);
        job_ = nullptr;  // under m_: a worker that has not registered yet now finds no job
    }

private:
    // Polls `ready` for up to spin_window; true when it became true.
    template <class P>
    static bool poll(P&& ready) {
        if (ready()) return true;
        const auto start = std::chrono::steady_clock::now();
        for (;;) {
            for (int i = 0; i < 64; ++i) {
                arch::cpu_relax();
                if (ready()) return true;
            }
            const auto waited = std::chrono::steady_clock::now() - start;
            if (waited >= spin_window) return false;
            if (waited >= spin_tight) std::this_thread::yield();
        }
    }

    // Claims tasks until none are left; the finisher of the last task wakes a sleeping run().
    void drain() {
        for (;;) {
            const std::size_t t = next_.fetch_add(1, std::memory_order_relaxed);
            if (t >= tasks_) return;
            (*job_)(t);
            if (pending_.fetch_sub(1, std::memory_order_acq_rel) == 1) {
                std::lock_guard<std::mutex> lk(m_);
                done_cv_.notify_one();
            }
        }
    }
    void worker_loop() {
        std::size_t seen = 0;
        for (;;) {
            poll([&] {
                return stop_.load(std::memory_order_acquire) || generation_.load(std::memory_order_acquire) != seen;
            });
            {
                std::unique_lock<std::mutex> lk(m_);
                cv_.wait(lk, [&] {
                    return stop_.load(std::memory_order_relaxed) || generation_.load(std::memory_order_relaxed) != seen;
                });
                if (stop_.load(std::memory_order_relaxed)) return;
                seen = generation_.load(std::memory_order_relaxed);
                if (job_ == nullptr) continue;
                active_.fetch_add(1, std::memory_order_relaxed);  // run() waits for it before reusing job_
            }
            drain();
            if (active_.fetch_sub(1, std::memory_order_acq_rel) == 1) {
                std::lock_guard<std::mutex> lk(m_);
                done_cv_.notify_one();
            }
        }
    }

    std::vector<std::thread> workers_;
    std::mutex m_, run_m_;
    std::condition_variable cv_, done_cv_;
    std::function<void(std::size_t)>* job_ = nullptr;  // guarded by m_; read in drain() by registered threads
    std::size_t tasks_ = 0;
    std::atomic<std::size_t> next_{0}, pending_{0}, active_{0}, generation_{0};
    std::atomic<bool> stop_{false};
};

// Floats per task of a memory-bound elementwise kernel split over a pool (activations, bias adds
// and sums, optimizer updates): 32 Ki floats take tens of microseconds, against ~1.5 us for the
// hand-off to a worker.
inline constexpr std::size_t elementwise_min_task = std::size_t(1) << 15;
// Items per task for such a kernel when each item (a row, a column) is `floats` floats.
inline constexpr std::size_t elementwise_grain(std::size_t floats) noexcept {
    return (elementwise_min_task + floats - 1) / (floats ? floats : 1);
}

// Calls f(lo, hi) for contiguous ranges that cover [0, n) in order: at most pool.size() of them,
// each of at least `grain` items (when n allows) and starting at a multiple of `align`; on the
// caller alone when one range is enough. For kernels whose every output element is computed the
// same way whatever the split, so the result never depends on the thread count.
template <class F>
void parallel_ranges(thread_pool& pool, std::size_t n, std::size_t grain, F&& f, std::size_t align = 1) {
    if (n == 0) return;
    const std::size_t g = grain ? grain : 1, a = align ? align : 1;
    const std::size_t tasks = std::min(pool.size(), std::max<std::size_t>(1, n / g));
    if (tasks <= 1) {
        f(std::size_t(0), n);
        return;
    }
    const std::size_t per = ((n + tasks - 1) / tasks + a - 1) / a * a;
    pool.run(tasks, [&](std::size_t t) {
        const std::size_t lo = std::min(n, t * per), hi = std::min(n, lo + per);
        if (lo < hi) f(lo, hi);
    });
}

namespace detail {
inline std::unique_ptr<thread_pool>& default_pool_slot() {
    static std::unique_ptr<thread_pool> p = std::make_unique<thread_pool>(1);
    return p;
}
}  // namespace detail

inline thread_pool& default_thread_pool() { return *detail::default_pool_slot(); }

// Not to be called while a kernel runs on the default pool.
inline void set_default_threads(std::size_t threads) {
    auto& slot = detail::default_pool_slot();
    if (slot->size() != threads) slot = std::make_unique<thread_pool>(threads);
}

}  // namespace vlat::kernels
