// vlat/kernels/attention_types.hpp -- shapes, strided operands and masks for attention kernels.
#pragma once

#include <cstddef>
#include <cstdint>

namespace vlat::kernels {

// q: (B, H, Tq, Dh), k and v: (B, H, Tk, Dh). Tq != Tk is cross-attention.
struct attention_shape {
    std::size_t B = 1, H = 1, Tq = 0, Tk = 0, Dh = 0;
};

// Element (b, h, t, d) lives at data[b*sb + h*sh + t*st + d] (d is unit-stride). The usual
// layouts: heads interleaved in a (B*T, H*Dh) activation matrix -> sb = T*H*Dh, sh = Dh,
// st = H*Dh; or contiguous (B, H, T, Dh) -> sb = H*T*Dh, sh = T*Dh, st = Dh.
template <class T>
struct strided4 {
    T* data = nullptr;
    std::size_t sb = 0, sh = 0, st = 0;
    T* at(std::size_t b, std::size_t h, std::size_t t) const noexcept { return data + b * sb + h * sh + t * st; }
    template <class U = T>
    operator strided4<const U>() const noexcept { return {data, sb, sh, st}; }
};

// Interleaved-heads view of a (B*T, H*Dh) row-major matrix with row stride ld (>= H*Dh).
template <class T>
strided4<T> heads_view(T* data, std::size_t T_, std::size_t Dh, std::size_t ld) noexcept {
    return {data, T_ * ld, Dh, ld};
}

enum class mask_kind : std::uint8_t {
    none,       // every query sees every key
    causal,     // query i sees key j iff j <= i + (Tk - Tq)  (bottom-right aligned: a KV-cache decode sees the prefix)
    prefix_lm,  // openpi: cumulative autoregressive flags c = cumsum(ar); i sees j iff c[j] <= c[i] (needs Tq == Tk)
};

// A mask is a kind plus optional key padding; both apply (AND).
//   ar_flags:  (B, T) 0/1 "starts a new causal block" flags for prefix_lm (openpi's ar_mask).
//   key_valid: (B, Tk) 1 for a real key, 0 for padding; null = all valid.
// Rows whose every key is masked produce output 0 and lse = -inf.
struct attention_mask {
    mask_kind kind = mask_kind::none;
    const std::uint8_t* ar_flags = nullptr;
    const std::uint8_t* key_valid = nullptr;
    // Cumulative flags for prefix_lm, (B, T): filled by prepare() from ar_flags; may be supplied.
    const std::int32_t* cum = nullptr;

    bool allowed(const attention_shape& s, std::size_t b, std::size_t i, std::size_t j) const noexcept {
        if (key_valid && !key_valid[b * s.Tk + j]) return false;
        switch (kind) {
            case mask_kind::none: return true;
            case mask_kind::causal: return j + s.Tq <= i + s.Tk;
            case mask_kind::prefix_lm: {
                if (cum) return cum[b * s.Tk + j] <= cum[b * s.Tk + i];
                // Recompute from flags (reference path; O(T) per call).
                std::int32_t ci = 0, cj = 0;
                for (std::size_t t = 0; t <= (i > j ? i : j); ++t) {
                    const std::int32_t f = ar_flags ? ar_flags[b * s.Tk + t] : 0;
                    if (t <= i) ci += f;
                    if (t <= j) cj += f;
                }
                return cj <= ci;
            }
        }
        return true;
    }
};

// Fills cum (B, T) = cumsum(ar_flags) per batch row.
inline void prefix_lm_cumsum(const std::uint8_t* ar_flags, std::size_t B, std::size_t T, std::int32_t* cum) noexcept {
    for (std::size_t b = 0; b < B; ++b) {
        std::int32_t c = 0;
        for (std::size_t t = 0; t < T; ++t) {
            c += ar_flags[b * T + t];
            cum[b * T + t] = c;
        }
    }
}

}  // namespace vlat::kernels
