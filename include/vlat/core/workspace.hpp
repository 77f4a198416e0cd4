// vlat/core/workspace.hpp -- a bump arena for activations, caches and scratch (one per thread).
//
// alloc<T>(n) returns 64-byte aligned, uninitialised storage for n T's. mark()/reset(m) release
// everything allocated after the mark. A fixed workspace throws vlat::error when it runs out,
// naming the request and the capacity; it never hands out overlapping or out-of-bounds memory.
// A growable workspace (the default) chains a new block instead, and the next full reset()
// coalesces all blocks into one, so a steady-state caller (policy act()) allocates nothing after
// its first call.
#pragma once

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <new>
#include <span>
#include <type_traits>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/tensor.hpp"

namespace vlat {

class workspace {
public:
    enum class growth { fixed, grow };

    struct marker {
        std::size_t block = 0;
        std::size_t offset = 0;
    };

    workspace() : workspace(0, growth::grow) {}
    explicit workspace(std::size_t capacity_bytes, growth g = growth::grow) : growth_(g) {
        if (capacity_bytes) blocks_.emplace_back(round_up(capacity_bytes));
    }
    workspace(const workspace&) = delete;
    workspace& operator=(const workspace&) = delete;
    workspace(workspace&&) noexcept = default;
    workspace& operator=(workspace&&) noexcept = default;

    template <class T>
    T* alloc(std::size_t n) {
        static_assert(std::is_trivially_copyable_v<T>, "workspace::alloc: T must be trivially copyable");
        VLAT_CHECK(n <= (std::size_t(-1) - alignment) / sizeof(T), "workspace: request of " << n << " elements overflows");
        return static_cast<T*>(alloc_bytes(n * sizeof(T)));
    }
    template <class T>
    std::span<T> alloc_span(std::size_t n) { return {alloc<T>(n), n}; }
    template <class T, std::size_t Cols>
    matrix_view<T, Cols> alloc_matrix(std::size_t rows) { return {alloc<T>(rows * Cols + (rows == 0)), rows}; }
    template <class T>
    dmatrix_view<T> alloc_dmatrix(std::size_t rows, std::size_t cols) {
        return {alloc<T>(rows * cols + (rows * cols == 0)), rows, cols, cols ? cols : 1};
    }

    void* alloc_bytes(std::size_t bytes) {
        const std::size_t need = round_up(bytes ? bytes : 1);
        if (!blocks_.empty()) {
            auto& b = blocks_[cur_];
            if (b.size() - off_ >= need) {
                void* p = b.data() + off_;
                off_ += need;
                bump_high_water();
                return p;
            }
            // Later (already allocated) blocks may fit.
            for (std::size_t i = cur_ + 1; i < blocks_.size(); ++i) {
                if (blocks_[i].size() >= need) {
                    cur_ = i;
                    off_ = need;
                    bump_high_water();
                    return blocks_[i].data();
                }
            }
        }
        VLAT_CHECK(growth_ == growth::grow, "workspace: out of memory: requested " << bytes << " bytes with "
                                                  << (blocks_.empty() ? 0 : blocks_[cur_].size() - off_) << " of "
                                                  << capacity() << " bytes free (fixed capacity)");
        const std::size_t last = blocks_.empty() ? 0 : blocks_.back().size();
        blocks_.emplace_back(round_up(std::max(need, 2 * last)));
        ++n_block_allocs_;
        cur_ = blocks_.size() - 1;
        off_ = need;
        bump_high_water();
        return blocks_.back().data();
    }

    marker mark() const noexcept { return {cur_, off_}; }
    void reset(marker m) {
        VLAT_CHECK(m.block < blocks_.size() || (blocks_.empty() && m.block == 0 && m.offset == 0),
                   "workspace::reset: marker block " << m.block << " of " << blocks_.size());
        cur_ = m.block;
        off_ = m.offset;
    }
    // Releases everything; if several blocks were chained, replaces them by one block large enough
    // for the high-water mark so that the next pass needs no further allocation.
    void reset() {
        if (blocks_.size() > 1) {
            std::size_t total = 0;
            for (auto& b : blocks_) total += b.size();
            blocks_.clear();
            blocks_.emplace_back(round_up(total));
            ++n_block_allocs_;
        }
        cur_ = 0;
        off_ = 0;
    }

    std::size_t capacity() const noexcept {
        std::size_t c = 0;
        for (auto& b : blocks_) c += b.size();
        return c;
    }
    std::size_t used() const noexcept {
        std::size_t u = off_;
        for (std::size_t i = 0; i < cur_ && i < blocks_.size(); ++i) u += blocks_[i].size();
        return u;
    }
    std::size_t high_water() const noexcept { return high_water_; }
    // Number of heap allocations made after construction (for "no allocation after warm-up" checks).
    std::size_t block_allocations() const noexcept { return n_block_allocs_; }

private:
    static std::size_t round_up(std::size_t b) { return (b + alignment - 1) / alignment * alignment; }
    void bump_high_water() noexcept {
        const std::size_t u = used();
        if (u > high_water_) high_water_ = u;
    }

    std::vector<aligned_buffer<std::byte>> blocks_;
    std::size_t cur_ = 0, off_ = 0, high_water_ = 0, n_block_allocs_ = 0;
    growth growth_ = growth::grow;
};

// RAII scope: everything allocated inside is released at scope exit.
class workspace_scope {
public:
    explicit workspace_scope(workspace& ws) : ws_(ws), m_(ws.mark()) {}
    ~workspace_scope() { ws_.reset(m_); }
    workspace_scope(const workspace_scope&) = delete;
    workspace_scope& operator=(const workspace_scope&) = delete;

private:
    workspace& ws_;
    workspace::marker m_;
};

}  // namespace vlat
