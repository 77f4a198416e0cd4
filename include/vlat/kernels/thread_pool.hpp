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

#include <atomic>
#include <condition_variable>
#include <cstddef>
#include <functional>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "vlat/core/assert.hpp"

namespace vlat::kernels {

class thread_pool {
public:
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
            stop_ = true;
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
            pending_ = tasks;
            ++generation_;
        }
        cv_.notify_all();
        drain();
        std::unique_lock<std::mutex> lk(m_);
        done_cv_.wait(lk, [this] { return pending_ == 0 && active_ == 0; });
        job_ = nullptr;
    }

private:
    // Claims tasks until none are left; the last finisher wakes run().
    void drain() {
        for (;;) {
            const std::size_t t = next_.fetch_add(1, std::memory_order_relaxed);
            if (t >= tasks_) return;
            (*job_)(t);
            std::lock_guard<std::mutex> lk(m_);
            if (--pending_ == 0 && active_ == 0) done_cv_.notify_one();
        }
    }
    void worker_loop() {
        std::size_t seen = 0;
        for (;;) {
            {
                std::unique_lock<std::mutex> lk(m_);
                cv_.wait(lk, [&] { return stop_ || generation_ != seen; });
                if (stop_) return;
                seen = generation_;
                if (job_ == nullptr) continue;
                ++active_;  // run() does not return (nor reuse job_/tasks_) while a worker drains
            }
            drain();
            std::lock_guard<std::mutex> lk(m_);
            if (--active_ == 0 && pending_ == 0) done_cv_.notify_one();
        }
    }

    std::vector<std::thread> workers_;
    std::mutex m_, run_m_;
    std::condition_variable cv_, done_cv_;
    std::function<void(std::size_t)>* job_ = nullptr;
    std::size_t tasks_ = 0, pending_ = 0, active_ = 0, generation_ = 0;
    std::atomic<std::size_t> next_{0};
    bool stop_ = false;
};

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
