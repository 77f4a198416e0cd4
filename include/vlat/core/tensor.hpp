// vlat/core/tensor.hpp -- aligned owning storage and row-major views.
//
// Dimension glossary, used by every shape comment in vlat:
//   N rows (= B*T flattened), B batch, T tokens, D model width, H heads, Dh head width,
//   A action dim, C chunk length, K codebook size, R LoRA rank, V vocabulary size.
//
// matrix_view<T, Cols>: rows runtime, Cols static, row stride `ld` (>= Cols, defaults to Cols).
// dmatrix_view<T>:      rows and cols runtime, row stride ld; for runtime-shaped data.
// aligned_buffer<T>:    64-byte aligned owning storage, deep-copied on copy.
// tensor<T, Cols>:      owning (rows x Cols) matrix, 64-byte aligned, zero-initialised.
#pragma once

#include <algorithm>
#include <cstddef>
#include <cstring>
#include <new>
#include <span>
#include <type_traits>
#include <utility>

#include "vlat/core/assert.hpp"

namespace vlat {

inline constexpr std::size_t alignment = 64;  // one cache line; covers AVX-512 aligned loads

// ------------------------------------------------------------------------------------------------
// aligned_buffer<T>: size runtime, storage 64-byte aligned, value-initialised, deep copy.
template <class T>
class aligned_buffer {
    static_assert(std::is_trivially_copyable_v<T>, "aligned_buffer: T must be trivially copyable");

public:
    aligned_buffer() = default;
    explicit aligned_buffer(std::size_t n) { resize(n); }
    aligned_buffer(const aligned_buffer& o) : aligned_buffer(o.size_) {
        if (size_) std::memcpy(data_, o.data_, size_ * sizeof(T));
    }
    aligned_buffer(aligned_buffer&& o) noexcept : data_(std::exchange(o.data_, nullptr)), size_(std::exchange(o.size_, 0)) {}
    aligned_buffer& operator=(const aligned_buffer& o) {
        if (this != &o) {
            aligned_buffer t(o);
            swap(t);
        }
        return *this;
    }
    aligned_buffer& operator=(aligned_buffer&& o) noexcept {
        aligned_buffer t(std::move(o));
        swap(t);
        return *this;
    }
    ~aligned_buffer() { release(); }

    // Discards the contents; new storage is zero-filled.
    void resize(std::size_t n) {
        if (n == size_) {
            fill(T{});
            return;
        }
        release();
        if (n == 0) return;
        VLAT_CHECK(n <= (std::size_t(-1) - alignment) / sizeof(T), "aligned_buffer: " << n << " elements overflow size_t");
        const std::size_t bytes = (n * sizeof(T) + alignment - 1) / alignment * alignment;
        data_ = static_cast<T*>(::operator new(bytes, std::align_val_t(alignment)));
        size_ = n;
        std::memset(static_cast<void*>(data_), 0, bytes);
    }
    void fill(T v) { std::fill(data_, data_ + size_, v); }
    void swap(aligned_buffer& o) noexcept {
        std::swap(data_, o.data_);
        std::swap(size_, o.size_);
    }

    T* data() noexcept { return data_; }
    const T* data() const noexcept { return data_; }
    std::size_t size() const noexcept { return size_; }
    bool empty() const noexcept { return size_ == 0; }
    T& operator[](std::size_t i) noexcept { VLAT_DEBUG_ASSERT(i < size_); return data_[i]; }
    const T& operator[](std::size_t i) const noexcept { VLAT_DEBUG_ASSERT(i < size_); return data_[i]; }
    T* begin() noexcept { return data_; }
    T* end() noexcept { return data_ + size_; }
    const T* begin() const noexcept { return data_; }
    const T* end() const noexcept { return data_ + size_; }
    std::span<T> span() noexcept { return {data_, size_}; }
    std::span<const T> span() const noexcept { return {data_, size_}; }

private:
    void release() noexcept {
        if (data_) ::operator delete(static_cast<void*>(data_), std::align_val_t(alignment));
        data_ = nullptr;
        size_ = 0;
    }
    T* data_ = nullptr;
    std::size_t size_ = 0;
};

// ------------------------------------------------------------------------------------------------
// dmatrix_view<T>: (rows, cols) row-major with row stride ld; fully runtime-shaped.
template <class T>
class dmatrix_view {
public:
    using value_type = std::remove_const_t<T>;
    dmatrix_view() = default;
    dmatrix_view(T* data, std::size_t rows, std::size_t cols) : dmatrix_view(data, rows, cols, cols) {}
    dmatrix_view(T* data, std::size_t rows, std::size_t cols, std::size_t ld) : data_(data), rows_(rows), cols_(cols), ld_(ld) {
        VLAT_CHECK(ld >= cols, "dmatrix_view: row stride " << ld << " < cols " << cols);
        VLAT_CHECK(data != nullptr || rows == 0 || cols == 0, "dmatrix_view: null data for a " << rows << "x" << cols << " view");
    }
    // View over a span that must hold at least rows*ld - (ld - cols) elements.
    dmatrix_view(std::span<T> s, std::size_t rows, std::size_t cols) : dmatrix_view(s.data(), rows, cols) {
        VLAT_CHECK(rows * cols <= s.size(), "dmatrix_view: storage of " << s.size() << " elements is too small for "
                                                                       << rows << "x" << cols << " = " << rows * cols);
    }
    template <class U>
        requires(std::is_same_v<const U, T> && !std::is_same_v<U, T>)
    dmatrix_view(const dmatrix_view<U>& o) : data_(o.data()), rows_(o.rows()), cols_(o.cols()), ld_(o.ld()) {}

    T* data() const noexcept { return data_; }
    std::size_t rows() const noexcept { return rows_; }
    std::size_t cols() const noexcept { return cols_; }
    std::size_t ld() const noexcept { return ld_; }
    std::size_t size() const noexcept { return rows_ * cols_; }
    bool contiguous() const noexcept { return ld_ == cols_ || rows_ <= 1; }
    T* row(std::size_t r) const noexcept { VLAT_DEBUG_ASSERT(r < rows_); return data_ + r * ld_; }
    T& operator()(std::size_t r, std::size_t c) const noexcept {
        VLAT_DEBUG_ASSERT(r < rows_ && c < cols_);
        return data_[r * ld_ + c];
    }
    // Rows [r0, r0 + n).
    dmatrix_view middle_rows(std::size_t r0, std::size_t n) const {
        VLAT_CHECK(r0 + n <= rows_, "dmatrix_view::middle_rows: rows [" << r0 << ", " << r0 + n << ") out of " << rows_);
        return {data_ + r0 * ld_, n, cols_, ld_};
    }
    // Columns [c0, c0 + n) of every row (a strided view).
    dmatrix_view middle_cols(std::size_t c0, std::size_t n) const {
        VLAT_CHECK(c0 + n <= cols_, "dmatrix_view::middle_cols: cols [" << c0 << ", " << c0 + n << ") out of " << cols_);
        return {data_ + c0, rows_, n, ld_};
    }

private:
    T* data_ = nullptr;
    std::size_t rows_ = 0, cols_ = 0, ld_ = 0;
};

// ------------------------------------------------------------------------------------------------
// matrix_view<T, Cols>: (rows, Cols) row-major, Cols static, row stride ld (runtime, >= Cols).
template <class T, std::size_t Cols>
class matrix_view {
    static_assert(Cols > 0, "matrix_view: Cols must be > 0");

public:
    using value_type = std::remove_const_t<T>;
    static constexpr std::size_t cols_v = Cols;

    matrix_view() = default;
    matrix_view(T* data, std::size_t rows) : matrix_view(data, rows, Cols) {}
    matrix_view(T* data, std::size_t rows, std::size_t ld) : data_(data), rows_(rows), ld_(ld) {
        VLAT_CHECK(ld >= Cols, "matrix_view: row stride " << ld << " < cols " << Cols);
        VLAT_CHECK(data != nullptr || rows == 0, "matrix_view: null data for " << rows << " rows of " << Cols);
    }
    // View over a span that must hold exactly or more than rows*Cols elements.
    matrix_view(std::span<T> s, std::size_t rows) : matrix_view(s.data(), rows) {
        VLAT_CHECK(rows * Cols <= s.size(), "matrix_view: storage of " << s.size() << " elements is too small for "
                                                                      << rows << "x" << Cols << " = " << rows * Cols);
    }
    template <class U>
        requires(std::is_same_v<const U, T> && !std::is_same_v<U, T>)
    matrix_view(const matrix_view<U, Cols>& o) : data_(o.data()), rows_(o.rows()), ld_(o.ld()) {}
    // From a runtime-shaped view: cols must match.
    explicit matrix_view(const dmatrix_view<T>& d) : matrix_view(checked_cols(d).data(), d.rows(), d.ld()) {}

    template <class U>
        requires(std::is_same_v<U, T> || std::is_same_v<U, const T>)
    operator dmatrix_view<U>() const { return {data_, rows_, Cols, ld_}; }
    dmatrix_view<T> dyn() const { return {data_, rows_, Cols, ld_}; }

    static constexpr std::size_t cols() noexcept { return Cols; }
    T* data() const noexcept { return data_; }
    std::size_t rows() const noexcept { return rows_; }
    std::size_t ld() const noexcept { return ld_; }
    std::size_t size() const noexcept { return rows_ * Cols; }
    bool contiguous() const noexcept { return ld_ == Cols || rows_ <= 1; }
    T* row(std::size_t r) const noexcept { VLAT_DEBUG_ASSERT(r < rows_); return data_ + r * ld_; }
    T& operator()(std::size_t r, std::size_t c) const noexcept {
        VLAT_DEBUG_ASSERT(r < rows_ && c < Cols);
        return data_[r * ld_ + c];
    }
    matrix_view middle_rows(std::size_t r0, std::size_t n) const {
        VLAT_CHECK(r0 + n <= rows_, "matrix_view::middle_rows: rows [" << r0 << ", " << r0 + n << ") out of " << rows_);
        return {data_ + r0 * ld_, n, ld_};
    }
    // Columns [C0, C0 + N) as a strided static view.
    template <std::size_t C0, std::size_t N>
    matrix_view<T, N> cols_slice() const {
        static_assert(C0 + N <= Cols, "matrix_view::cols_slice: column range exceeds Cols");
        return {data_ + C0, rows_, ld_};
    }

private:
    static const dmatrix_view<T>& checked_cols(const dmatrix_view<T>& d) {
        VLAT_CHECK(d.cols() == Cols, "matrix_view: runtime view has " << d.cols() << " cols, expected " << Cols);
        return d;
    }
    T* data_ = nullptr;
    std::size_t rows_ = 0, ld_ = Cols;
};

// Runtime check that two views have equal row counts, naming both in the message.
template <class A, class B>
void check_same_rows(const A& a, const B& b, const char* what) {
    VLAT_CHECK(a.rows() == b.rows(), what << ": row counts differ: " << a.rows() << " vs " << b.rows());
}

// ------------------------------------------------------------------------------------------------
// tensor<T, Cols>: an owning (rows, Cols) matrix; rows set at run time.
template <class T, std::size_t Cols>
class tensor {
public:
    tensor() = default;
    explicit tensor(std::size_t rows) : buf_(rows * Cols), rows_(rows) {}
    void resize(std::size_t rows) {
        buf_.resize(rows * Cols);
        rows_ = rows;
    }
    matrix_view<T, Cols> view() noexcept { return {buf_.data(), rows_, Cols}; }
    matrix_view<const T, Cols> view() const noexcept { return {buf_.data(), rows_, Cols}; }
    matrix_view<const T, Cols> cview() const noexcept { return view(); }
    operator matrix_view<T, Cols>() noexcept { return view(); }
    operator matrix_view<const T, Cols>() const noexcept { return view(); }
    T* data() noexcept { return buf_.data(); }
    const T* data() const noexcept { return buf_.data(); }
    std::size_t rows() const noexcept { return rows_; }
    static constexpr std::size_t cols() noexcept { return Cols; }
    std::size_t size() const noexcept { return rows_ * Cols; }
    T& operator()(std::size_t r, std::size_t c) noexcept { return buf_[r * Cols + c]; }
    const T& operator()(std::size_t r, std::size_t c) const noexcept { return buf_[r * Cols + c]; }
    void fill(T v) { buf_.fill(v); }
    std::span<T> span() noexcept { return buf_.span(); }
    std::span<const T> span() const noexcept { return buf_.span(); }

private:
    aligned_buffer<T> buf_;
    std::size_t rows_ = 0;
};

// dtensor<T>: an owning runtime-shaped (rows, cols) matrix.
template <class T>
class dtensor {
public:
    dtensor() = default;
    dtensor(std::size_t rows, std::size_t cols) : buf_(rows * cols), rows_(rows), cols_(cols) {}
    void resize(std::size_t rows, std::size_t cols) {
        buf_.resize(rows * cols);
        rows_ = rows;
        cols_ = cols;
    }
    dmatrix_view<T> view() noexcept { return {buf_.data(), rows_, cols_, cols_ ? cols_ : 1}; }
    dmatrix_view<const T> view() const noexcept { return {buf_.data(), rows_, cols_, cols_ ? cols_ : 1}; }
    T* data() noexcept { return buf_.data(); }
    const T* data() const noexcept { return buf_.data(); }
    std::size_t rows() const noexcept { return rows_; }
    std::size_t cols() const noexcept { return cols_; }
    std::size_t size() const noexcept { return rows_ * cols_; }
    T& operator()(std::size_t r, std::size_t c) noexcept { return buf_[r * cols_ + c]; }
    const T& operator()(std::size_t r, std::size_t c) const noexcept { return buf_[r * cols_ + c]; }
    void fill(T v) { buf_.fill(v); }
    std::span<T> span() noexcept { return buf_.span(); }
    std::span<const T> span() const noexcept { return buf_.span(); }

private:
    aligned_buffer<T> buf_;
    std::size_t rows_ = 0, cols_ = 0;
};

}  // namespace vlat
