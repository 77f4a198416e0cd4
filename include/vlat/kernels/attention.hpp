// vlat/kernels/attention.hpp -- fused scaled-dot-product attention (flash style), written once over
// simd::vec<float, Abi>.
//   attention_forward:  o = softmax(scale * q k^T + mask) v, and the row log-sum-exp for backward
//   attention_backward: dq, dk, dv from dO, recomputing probabilities from lse (flash style)
// Shapes, operand strides and mask semantics: kernels/attention_types.hpp. Oracle: ref/attention_ref.hpp.
//
// Algorithm (forward, per batch b and head h; Dao et al., FlashAttention, 2022, Alg. 1):
//   * every mask is reduced to a per-query key limit lim[i] (keys j >= lim[i] are hidden) plus an
//     additive key bias (0 or -inf, from key padding): causal gives lim[i] = i + 1 + Tk - Tq, and
//     prefix-LM gives lim[i] = #{j : cum[j] <= cum[i]} because cum is non-decreasing;
//   * queries go in blocks of 2 vectors (32 with AVX-512), transposed and pre-scaled into Qt
//     (Dh, 32); the score tile is computed transposed, S^T = K Qt, 8 keys x 2 vectors of queries
//     per register tile, reading K rows in place; so the query index runs along the lanes and the
//     online softmax (row max m, rescale exp(m_old - m_new), row sum l) is lane-wise over 64-key
//     steps, without horizontal reductions;
//   * V is packed row-major (Tk, Dh), zero-padded to whole vectors, and O += P V runs 4 query
//     rows x up to 4 vectors of Dh per register tile, P broadcast from the stored P^T tile;
//   * key steps at or beyond every query's limit are skipped (causal does about half the work);
//   * o = O / l and lse = m + log l at the end; a row with no visible key gives o = 0, lse = -inf.
// Backward (FlashAttention-2, Alg. 2): per 4-row micro-tile and key tile, P = exp(S - lse),
//   dP = dO V^T, dS = P * (dP - rowsum(dO * O)), dV += P^T dO, dK += scale dS^T Q, dQ += scale dS K.
//
// Dh = 32, 64 and 128 run compile-time-width kernels (the runtime Dh is switched onto them); any
// other Dh runs the same kernels with a runtime width. Scratch (forward: packed V, Qt and the P^T
// tile; backward: packed K and V, tiles, dK/dV accumulators) lives in a thread_local buffer that
// grows to the largest problem seen on the thread and is then reused: steady-state calls
// allocate nothing. Deterministic (fixed reduction order). When the default thread pool has more
// than one thread and a call has at least 2^16 multiply-adds, its (b, h) pairs are shared out
// over the pool, each pair computed exactly as in the one-thread call (bitwise equal results).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>

#include "vlat/core/assert.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/kernels/attention_types.hpp"
#include "vlat/kernels/ref/attention_ref.hpp"
#include "vlat/kernels/simd/vec.hpp"
#include "vlat/kernels/thread_pool.hpp"

namespace vlat::kernels {

namespace detail::attn {

inline constexpr std::size_t mr = 4;           // query rows per micro-tile
inline constexpr float neg_inf = -std::numeric_limits<float>::infinity();

inline constexpr std::size_t round_up(std::size_t n, std::size_t m) noexcept { return (n + m - 1) / m * m; }

// 0, 1, ..., 63: lane indices for the key-limit compare (a key tile is at most 4 x 16 lanes).
alignas(64) inline constexpr float iota64[64] = {
    0,  1,  2,  3,  4,  5,  6,  7,  8,  9,  10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21,
    22, 23, 24, 25, 26, 27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43,
    44, 45, 46, 47, 48, 49, 50, 51, 52, 53, 54, 55, 56, 57, 58, 59, 60, 61, 62, 63};

// Per-thread scratch: grows, never shrinks.
struct scratch {
    aligned_buffer<float> f;
    aligned_buffer<std::int32_t> i;
    float* floats(std::size_t n) {
        if (f.size() < n) f.resize(n);
        return f.data();
    }
    std::int32_t* ints(std::size_t n) {
        if (i.size() < n) i.resize(n);
        return i.data();
    }
};
inline scratch& thread_scratch() {
    thread_local scratch s;
    return s;
}

inline void check_operands(const char* what, const attention_shape& s, const attention_mask& m) {
    VLAT_CHECK(s.Dh > 0 || s.B * s.H * s.Tq == 0, what << ": Dh = 0 with B " << s.B << ", H " << s.H << ", Tq " << s.Tq);
    VLAT_CHECK(m.kind != mask_kind::prefix_lm || s.Tq == s.Tk,
               what << ": prefix_lm mask needs Tq == Tk, got Tq " << s.Tq << ", Tk " << s.Tk);
}
inline void check_data(const char* what, const attention_shape& s, const void* q, const void* k, const void* v,
                       const void* o) {
    VLAT_CHECK(s.B * s.H * s.Tq == 0 || (q && o && (s.Tk == 0 || (k && v))),
               what << ": q, k, v or o is null with B " << s.B << ", H " << s.H << ", Tq " << s.Tq << ", Tk " << s.Tk);
}

// lim (Tq) for batch row b: keys [0, lim[i]) pass the kind rule for query i. cum_tmp: (Tk) scratch.
inline void key_limits(const char* what, const attention_shape& s, const attention_mask& m, std::size_t b,
                       std::int32_t* lim, std::int32_t* cum_tmp) {
    const auto Tk = static_cast<std::int64_t>(s.Tk), Tq = static_cast<std::int64_t>(s.Tq);
    switch (m.kind) {
        case mask_kind::none:
            for (std::size_t i = 0; i < s.Tq; ++i) lim[i] = static_cast<std::int32_t>(Tk);
            return;
        case mask_kind::causal:
            for (std::size_t i = 0; i < s.Tq; ++i)
                lim[i] = static_cast<std::int32_t>(std::clamp<std::int64_t>(std::int64_t(i) + 1 + Tk - Tq, 0, Tk));
            return;
        case mask_kind::prefix_lm: {
            const std::int32_t* cum = m.cum ? m.cum + b * s.Tk : cum_tmp;
            if (!m.cum) {
                std::int32_t c = 0;
                for (std::size_t t = 0; t < s.Tk; ++t) {
                    c += m.ar_flags ? m.ar_flags[b * s.Tk + t] : 0;
                    cum_tmp[t] = c;
                }
            }
            for (std::size_t t = 1; t < s.Tk; ++t)
                VLAT_CHECK(cum[t] >= cum[t - 1], what << ": prefix_lm cum decreases at batch " << b << ", token " << t
                                                      << " (" << cum[t - 1] << " -> " << cum[t] << ")");
            // cum is non-decreasing, so {j : cum[j] <= cum[i]} = [0, lim[i]) and lim is non-decreasing.
            std::size_t j = 0;
            for (std::size_t i = 0; i < s.Tq; ++i) {
                while (j < s.Tk && cum[j] <= cum[i]) ++j;
                lim[i] = static_cast<std::int32_t>(j);
            }
            return;
        }
    }
}

// bias (Tkp): 0 for a visible key of batch row b, -inf for padding and for j >= Tk.
inline void key_bias(const attention_shape& s, const attention_mask& m, std::size_t b, std::size_t Tkp, float* bias) {
    for (std::size_t j = 0; j < Tkp; ++j)
        bias[j] = (j < s.Tk && (!m.key_valid || m.key_valid[b * s.Tk + j])) ? 0.f : neg_inf;
}

// xt (dh, ld) <- x(b, h, 0:T, 0:dh)^T, in blocks of 16 tokens: the 16 source rows stay in L1 while
// their columns are written, 16 contiguous floats (one cache line) per destination row. ld is
// padded off powers of two (packed_ld) so the destination lines do not all fall in the same L1 sets.
inline void pack_transposed(strided4<const float> x, std::size_t b, std::size_t h, std::size_t T, std::size_t dh,
                            float* xt, std::size_t ld) noexcept {
    const float* base = x.at(b, h, 0);
    for (std::size_t j0 = 0; j0 < T; j0 += 16) {
        const std::size_t nj = std::min<std::size_t>(16, T - j0);
        for (std::size_t d = 0; d < dh; ++d) {
            float* row = xt + d * ld + j0;
            const float* col = base + j0 * x.st + d;
            for (std::size_t j = 0; j < nj; ++j) row[j] = col[j * x.st];
        }
    }
}
// Row stride of a packed (dh, T) operand: T rounded up to whole vectors, plus one vector when
// that is a multiple of 64 floats, so consecutive rows map to different L1 sets.
inline constexpr std::size_t packed_ld(std::size_t T, std::size_t L) noexcept {
    const std::size_t t = round_up(T, L);
    return t % 64 == 0 ? t + L : t;
}
// xp (T, ld) <- x(b, h, 0:T, 0:dh).
inline void pack_rows(strided4<const float> x, std::size_t b, std::size_t h, std::size_t T, std::size_t dh, float* xp,
                      std::size_t ld) noexcept {
    for (std::size_t j = 0; j < T; ++j) {
        const float* xj = x.at(b, h, j);
        float* row = xp + j * ld;
        for (std::size_t d = 0; d < dh; ++d) row[d] = xj[d];
    }
}

template <class V, std::size_t DH>
struct fused {
    static constexpr std::size_t L = V::lanes;
    static constexpr std::size_t bk = 4 * L;  // keys per tile
    static_assert(bk <= 64, "attention: key tile exceeds the iota table");

    // s (mr x NK vectors) = a (mr x dh, ld lda) * bt[:, 0 : NK L] (bt: dh x *, ld ldb, aligned).
    template <std::size_t NK>
    static void scores(const float* a, std::size_t lda, const float* bt, std::size_t ldb, std::size_t dh_rt,
                       V (&s)[mr][4]) noexcept {
        const std::size_t dh = DH ? DH : dh_rt;
        for (std::size_t r = 0; r < mr; ++r)
            for (std::size_t c = 0; c < NK; ++c) s[r][c] = V::zero();
        for (std::size_t d = 0; d < dh; ++d) {
            V kv[NK];
            for (std::size_t c = 0; c < NK; ++c) kv[c] = V::loadu_reg(bt + d * ldb + c * L);  // reused mr times
            for (std::size_t r = 0; r < mr; ++r) {
                const V qv = V::broadcast(a[r * lda + d]);
                for (std::size_t c = 0; c < NK; ++c) s[r][c] = fma(qv, kv[c], s[r][c]);
            }
        }
    }

    // s[r] += bias (null: no padding); keys at or beyond lim[r] (absolute index j0 + lane) become -inf.
    template <std::size_t NK>
    static void apply_mask(V (&s)[mr][4], const float* bias, std::size_t j0, const std::int32_t* lim) noexcept {
        for (std::size_t c = 0; bias && c < NK; ++c) {
            const V bv = V::load(bias + j0 + c * L);
            for (std::size_t r = 0; r < mr; ++r) s[r][c] = s[r][c] + bv;
        }
        for (std::size_t r = 0; r < mr; ++r) {
            if (std::size_t(lim[r]) >= j0 + NK * L) continue;
            const V lv = V::broadcast(float(lim[r]) - float(j0) - 0.5f);
            for (std::size_t c = 0; c < NK; ++c)
                s[r][c] = select_gt(V::load(iota64 + c * L), lv, V::broadcast(neg_inf), s[r][c]);
        }
    }

    // acc (mr x CH vectors at y, ld ldy) = alpha[r] * acc + p (mr x nk) * x (nk x CH L, ld ldx), where
    // p(r, j) = p[r * prs + j * pjs] (row-major P or P^T).
    template <std::size_t CH>
    static void rank_update(float* y, std::size_t ldy, const float* alpha, const float* p, std::size_t prs,
                            std::size_t pjs, const float* x, std::size_t ldx, std::size_t nk) noexcept {
        V acc[mr][CH];
        for (std::size_t r = 0; r < mr; ++r) {
            const V a = V::broadcast(alpha ? alpha[r] : 1.f);
            for (std::size_t c = 0; c < CH; ++c) acc[r][c] = V::load(y + r * ldy + c * L) * a;
        }
        for (std::size_t j = 0; j < nk; ++j) {
            V xv[CH];
            for (std::size_t c = 0; c < CH; ++c) xv[c] = V::loadu_reg(x + j * ldx + c * L);  // reused mr times
            for (std::size_t r = 0; r < mr; ++r) {
                const V pv = V::broadcast(p[r * prs + j * pjs]);
                for (std::size_t c = 0; c < CH; ++c) acc[r][c] = fma(pv, xv[c], acc[r][c]);
            }
        }
        for (std::size_t r = 0; r < mr; ++r)
            for (std::size_t c = 0; c < CH; ++c) acc[r][c].store(y + r * ldy + c * L);
    }

    // y[j] (nk rows x CH vectors, ld ldy) += sum_r p[r][j] * x[r] (x: mr x CH L, ld ldx).
    template <std::size_t CH>
    static void outer_update(float* y, std::size_t ldy, const float* p, const float* x, std::size_t ldx,
                             std::size_t nk) noexcept {
        V xv[mr][CH];
        for (std::size_t r = 0; r < mr; ++r)
            for (std::size_t c = 0; c < CH; ++c) xv[r][c] = V::load(x + r * ldx + c * L);
        for (std::size_t j = 0; j < nk; ++j) {
            V acc[CH];
            for (std::size_t c = 0; c < CH; ++c) acc[c] = V::load(y + j * ldy + c * L);
            for (std::size_t r = 0; r < mr; ++r) {
                const V pv = V::broadcast(p[r * bk + j]);
                for (std::size_t c = 0; c < CH; ++c) acc[c] = fma(pv, xv[r][c], acc[c]);
            }
            for (std::size_t c = 0; c < CH; ++c) acc[c].store(y + j * ldy + c * L);
        }
    }

    // Splits the Dh vectors into chunks of at most 4 (the register budget) and runs F<CH> on each.
    template <class F>
    static void for_chunks(std::size_t dhv, F&& f) {
        for (std::size_t c0 = 0; c0 < dhv; c0 += 4) {
            switch (std::min<std::size_t>(4, dhv - c0)) {
                case 4: f.template operator()<4>(c0 * L); break;
                case 3: f.template operator()<3>(c0 * L); break;
                case 2: f.template operator()<2>(c0 * L); break;
                default: f.template operator()<1>(c0 * L); break;
            }
        }
    }

    template <class F>
    static void with_nk(std::size_t nkv, F&& f) {
        switch (nkv) {
            case 4: f.template operator()<4>(); break;
            case 3: f.template operator()<3>(); break;
            case 2: f.template operator()<2>(); break;
            default: f.template operator()<1>(); break;
        }
    }

    // ---------------------------------------------------------------------------------------------
    // Forward. Scores are computed transposed, S^T (keys x queries), so the query index runs along
    // the vector lanes: K rows are read in place (a broadcast per element, no transpose), and the
    // online-softmax max, rescale and sum are lane-wise across keys (no horizontal reductions).
    // QV query vectors per block (QV L >= mr queries): 2 (32 queries with AVX-512), or 1 when Tq
    // fits one vector (flow-head self-attention over 8 action tokens), so short rows waste less.
    static constexpr std::size_t nj = 8;         // keys per S^T micro-tile: nj x qv accumulators
    static constexpr std::size_t fbk = 64;       // keys per softmax step (a multiple of nj)

    // acc (nj keys x QV vectors) = K rows kr[0..nj) (dh each) . qt (dh x QV L, aligned).
    template <std::size_t QV>
    static void scores_t(const float* const* kr, const float* qt, std::size_t dh_rt, V (&acc)[nj][QV]) noexcept {
        constexpr std::size_t qv = QV, qbk = QV * L;
        const std::size_t dh = DH ? DH : dh_rt;
        for (std::size_t j = 0; j < nj; ++j)
            for (std::size_t c = 0; c < qv; ++c) acc[j][c] = V::zero();
        for (std::size_t d = 0; d < dh; ++d) {
            V qd[qv];
            for (std::size_t c = 0; c < qv; ++c) qd[c] = V::load(qt + d * qbk + c * L);
            for (std::size_t j = 0; j < nj; ++j) {
                const V kb = V::broadcast(kr[j][d]);
                for (std::size_t c = 0; c < qv; ++c) acc[j][c] = fma(kb, qd[c], acc[j][c]);
            }
        }
    }

    static void forward(const attention_shape& s, strided4<const float> q, strided4<const float> k,
                        strided4<const float> v, strided4<float> o, float* lse, const attention_mask& m, float scale) {
        if (s.Tq <= L && L >= mr)
            forward_qv<1>(s, q, k, v, o, lse, m, scale);
        else
            forward_qv<(L >= 2 ? 2 : 4)>(s, q, k, v, o, lse, m, scale);
    }

    template <std::size_t QV>
    static void forward_qv(const attention_shape& s, strided4<const float> q, strided4<const float> k,
                           strided4<const float> v, strided4<float> o, float* lse, const attention_mask& m,
                           float scale) {
        constexpr std::size_t qv = QV, qbk = QV * L;
        const std::size_t dh = DH ? DH : s.Dh;
        const std::size_t dhp = round_up(dh, L), dhv = dhp / L;
        const std::size_t tkr = round_up(std::max<std::size_t>(s.Tk, 1), nj);

        scratch& sc = thread_scratch();
        std::size_t off = 0;
        auto carve = [&](std::size_t n) {
            const std::size_t at = off;
            off += round_up(n, 16);
            return at;
        };
        const std::size_t o_vp = carve(tkr * dhp), o_qt = carve(dh * qbk), o_ob = carve(qbk * dhp),
                          o_sb = carve(fbk * qbk), o_ml = carve(4 * qbk), o_zero = carve(dh);
        float* base = sc.floats(off);
        float *vp = base + o_vp, *qt = base + o_qt, *ob = base + o_ob, *sb = base + o_sb, *mrow = base + o_ml,
              *lrow = mrow + qbk, *alpha = lrow + qbk, *limf = alpha + qbk, *zero_row = base + o_zero;
        std::int32_t* ib = sc.ints(round_up(s.Tq, 16) + s.Tk);
        std::int32_t *lim_all = ib, *cum_tmp = ib + round_up(s.Tq, 16);

        // Padding rows and columns of the packed V stay 0 (pack_rows writes only the rest).
        if (dhp != dh)
            for (std::size_t i = 0; i < tkr * dhp; ++i) vp[i] = 0.f;
        else
            for (std::size_t i = s.Tk * dhp; i < tkr * dhp; ++i) vp[i] = 0.f;
        // Scores in log2 units (scale log2 e folded into Qt), so the softmax uses exp2.
        const float scale2 = scale * 1.4426950408889634f;
        for (std::size_t d = 0; d < dh; ++d) zero_row[d] = 0.f;
        const V ninf = V::broadcast(neg_inf);

        for (std::size_t b = 0; b < s.B; ++b) {
            key_limits("attention_forward", s, m, b, lim_all, cum_tmp);
            const std::uint8_t* valid = m.key_valid ? m.key_valid + b * s.Tk : nullptr;
            for (std::size_t h = 0; h < s.H; ++h) {
                pack_rows(v, b, h, s.Tk, dh, vp, dhp);
                for (std::size_t i0 = 0; i0 < s.Tq; i0 += qbk) {
                    const std::size_t nr = std::min(qbk, s.Tq - i0);
                    std::int32_t kend = 0, kmin = std::numeric_limits<std::int32_t>::max();
                    for (std::size_t i = 0; i < qbk; ++i) {
                        const std::int32_t li = i < nr ? lim_all[i0 + i] : 0;
                        kend = std::max(kend, li);
                        kmin = std::min(kmin, li);
                        limf[i] = float(li);
                        mrow[i] = neg_inf;
                        lrow[i] = 0.f;
                    }
                    for (std::size_t i = 0; i < qbk * dhp; ++i) ob[i] = 0.f;
                    for (std::size_t i = 0; i < qbk; ++i) {
                        const float* qi = i < nr ? q.at(b, h, i0 + i) : zero_row;
                        for (std::size_t d = 0; d < dh; ++d) qt[d * qbk + i] = qi[d] * scale2;
                    }
                    V limv[qv];
                    for (std::size_t c = 0; c < qv; ++c) limv[c] = V::load(limf + c * L);

                    for (std::size_t j0 = 0; j0 < std::size_t(kend); j0 += fbk) {
                        const std::size_t nk = std::min(fbk, std::size_t(kend) - j0);
                        const std::size_t nkr = round_up(nk, nj);
                        V mt[qv];
                        for (std::size_t c = 0; c < qv; ++c) mt[c] = ninf;
                        for (std::size_t jj = 0; jj < nkr; jj += nj) {
                            const float* kr[nj];
                            for (std::size_t t = 0; t < nj; ++t) {
                                const std::size_t j = j0 + jj + t;
                                kr[t] = j < s.Tk ? k.at(b, h, j) : zero_row;
                            }
                            V acc[nj][qv];
                            scores_t<QV>(kr, qt, dh, acc);
                            if (!valid && j0 + jj + nj <= std::size_t(kmin)) {  // every key visible to every query
                                for (std::size_t t = 0; t < nj; ++t)
                                    for (std::size_t c = 0; c < qv; ++c) {
                                        mt[c] = max(mt[c], acc[t][c]);
                                        acc[t][c].store(sb + (jj + t) * qbk + c * L);
                                    }
                                continue;
                            }
                            for (std::size_t t = 0; t < nj; ++t) {
                                const std::size_t j = j0 + jj + t;
                                // Key j is visible to query lane i iff lim[i] > j and j is not padding.
                                const bool pad = valid && (j >= s.Tk || !valid[j]);
                                const V jv = V::broadcast(pad ? 3e38f : float(j));
                                for (std::size_t c = 0; c < qv; ++c) {
                                    const V sv = select_gt(limv[c], jv, acc[t][c], ninf);
                                    mt[c] = max(mt[c], sv);
                                    sv.store(sb + (jj + t) * qbk + c * L);
                                }
                            }
                        }
                        // Online softmax, lane-wise per query: m_new = max(m, tile max); a row that
                        // has seen no visible key yet uses 0 as its shift so that exp(-inf - 0) = 0.
                        for (std::size_t c = 0; c < qv; ++c) {
                            const V mold = V::load(mrow + c * L);
                            const V mnew = max(mold, mt[c]);
                            const V shift = select_gt(mnew, ninf, mnew, V::zero());
                            simd::exp2(mold - shift).store(alpha + c * L);
                            mnew.store(mrow + c * L);
                            V sum0 = V::zero(), sum1 = V::zero();
                            std::size_t j = 0;
                            for (; j + 2 <= nkr; j += 2) {
                                const V p0 = simd::exp2(V::load(sb + j * qbk + c * L) - shift);
                                const V p1 = simd::exp2(V::load(sb + (j + 1) * qbk + c * L) - shift);
                                p0.store(sb + j * qbk + c * L);
                                p1.store(sb + (j + 1) * qbk + c * L);
                                sum0 = sum0 + p0;
                                sum1 = sum1 + p1;
                            }
                            for (; j < nkr; ++j) {
                                const V p = simd::exp2(V::load(sb + j * qbk + c * L) - shift);
                                p.store(sb + j * qbk + c * L);
                                sum0 = sum0 + p;
                            }
                            fma(V::load(lrow + c * L), V::load(alpha + c * L), sum0 + sum1).store(lrow + c * L);
                        }
                        // O[i] = alpha[i] O[i] + sum_j P[i][j] V[j], 4 query rows at a time.
                        for (std::size_t r0 = 0; r0 < nr; r0 += mr)
                            for_chunks(dhv, [&]<std::size_t CH>(std::size_t d0) {
                                rank_update<CH>(ob + r0 * dhp + d0, dhp, alpha + r0, sb + r0, 1, qbk,
                                                vp + j0 * dhp + d0, dhp, nk);
                            });
                    }
                    for (std::size_t r = 0; r < nr; ++r) {
                        float* oi = o.at(b, h, i0 + r);
                        const std::size_t row = (b * s.H + h) * s.Tq + i0 + r;
                        if (lrow[r] == 0.f) {
                            for (std::size_t d = 0; d < dh; ++d) oi[d] = 0.f;
                            if (lse) lse[row] = neg_inf;
                            continue;
                        }
                        const float inv = 1.f / lrow[r];
                        const float* orow = ob + r * dhp;
                        for (std::size_t d = 0; d < dh; ++d) oi[d] = orow[d] * inv;
                        if (lse) lse[row] = mrow[r] * 0.6931471805599453f + std::log(lrow[r]);
                    }
                }
            }
        }
    }

    // ---------------------------------------------------------------------------------------------
    static void backward(const attention_shape& s, strided4<const float> q, strided4<const float> k,
                         strided4<const float> v, strided4<const float> o, const float* lse,
                         strided4<const float> dout, strided4<float> dq, strided4<float> dk, strided4<float> dv,
                         const attention_mask& m, float scale) {
        const std::size_t dh = DH ? DH : s.Dh;
        const std::size_t dhp = round_up(dh, L), dhv = dhp / L;
        const std::size_t tkp = packed_ld(std::max<std::size_t>(s.Tk, 1), L);

        scratch& sc = thread_scratch();
        std::size_t off = 0;
        auto carve = [&](std::size_t n) {
            const std::size_t at = off;
            off += round_up(n, 16);
            return at;
        };
        const std::size_t o_kt = carve(dh * tkp), o_vt = carve(dh * tkp), o_kp = carve(tkp * dhp),
                          o_dk = carve(tkp * dhp), o_dv = carve(tkp * dhp), o_bias = carve(tkp),
                          o_qb = carve(mr * dhp), o_dob = carve(mr * dhp), o_dqb = carve(mr * dhp),
                          o_pb = carve(mr * bk), o_dsb = carve(mr * bk);
        float* base = sc.floats(off);
        float *kt = base + o_kt, *vt = base + o_vt, *kp = base + o_kp, *dka = base + o_dk, *dva = base + o_dv,
              *bias = base + o_bias, *qb = base + o_qb, *dob = base + o_dob, *dqb = base + o_dqb, *pb = base + o_pb,
              *dsb = base + o_dsb;
        std::int32_t* ib = sc.ints(round_up(s.Tq, 16) + s.Tk + mr);
        std::int32_t *lim_all = ib, *cum_tmp = ib + round_up(s.Tq, 16), *lim = cum_tmp + s.Tk;

        for (std::size_t i = 0; i < dh * tkp; ++i) kt[i] = vt[i] = 0.f;
        for (std::size_t i = 0; i < tkp * dhp; ++i) kp[i] = 0.f;
        for (std::size_t i = 0; i < mr * dhp; ++i) qb[i] = dob[i] = 0.f;

        for (std::size_t b = 0; b < s.B; ++b) {
            key_limits("attention_backward", s, m, b, lim_all, cum_tmp);
            key_bias(s, m, b, tkp, bias);
            for (std::size_t h = 0; h < s.H; ++h) {
                pack_transposed(k, b, h, s.Tk, dh, kt, tkp);
                pack_transposed(v, b, h, s.Tk, dh, vt, tkp);
                pack_rows(k, b, h, s.Tk, dh, kp, dhp);
                for (std::size_t i = 0; i < tkp * dhp; ++i) dka[i] = dva[i] = 0.f;
                for (std::size_t i0 = 0; i0 < s.Tq; i0 += mr) {
                    const std::size_t nr = std::min(mr, s.Tq - i0);
                    float lrow[mr], delta[mr];
                    std::int32_t kend = 0;
                    for (std::size_t r = 0; r < mr; ++r) {
                        float* qr = qb + r * dhp;
                        float* dor = dob + r * dhp;
                        for (std::size_t d = 0; d < dhp; ++d) dqb[r * dhp + d] = 0.f;
                        const std::size_t row = (b * s.H + h) * s.Tq + i0 + r;
                        // A fully masked row (lse = -inf) and a padding row get lse = +inf, so p = 0.
                        if (r < nr && lse[row] != neg_inf) {
                            lim[r] = lim_all[i0 + r];
                            lrow[r] = lse[row];
                            const float* qi = q.at(b, h, i0 + r);
                            const float* di = dout.at(b, h, i0 + r);
                            for (std::size_t d = 0; d < dh; ++d) {
                                qr[d] = qi[d] * scale;
                                dor[d] = di[d];
                            }
                            // delta = rowsum(dO * O): O(Dh) per row, accumulated in double.
                            const float* oi = o.at(b, h, i0 + r);
                            double dl = 0;
                            for (std::size_t d = 0; d < dh; ++d) dl += double(di[d]) * double(oi[d]);
                            delta[r] = static_cast<float>(dl);
                        } else {
                            lim[r] = 0;
                            lrow[r] = std::numeric_limits<float>::infinity();
                            delta[r] = 0.f;
                            for (std::size_t d = 0; d < dh; ++d) qr[d] = dor[d] = 0.f;
                        }
                        kend = std::max(kend, lim[r]);
                    }
                    for (std::size_t j0 = 0; j0 < std::size_t(kend); j0 += bk) {
                        const std::size_t nk = std::min(bk, std::size_t(kend) - j0);
                        with_nk((nk + L - 1) / L, [&]<std::size_t NK>() {
                            V sv[mr][4], dp[mr][4];
                            scores<NK>(qb, dhp, kt + j0, tkp, dh, sv);
                            apply_mask<NK>(sv, m.key_valid ? bias : nullptr, j0, lim);
                            scores<NK>(dob, dhp, vt + j0, tkp, dh, dp);
                            for (std::size_t r = 0; r < mr; ++r) {
                                const V lv = V::broadcast(lrow[r]), dl = V::broadcast(delta[r]);
                                for (std::size_t c = 0; c < NK; ++c) {
                                    const V p = simd::exp(sv[r][c] - lv);
                                    p.store(pb + r * bk + c * L);
                                    (p * (dp[r][c] - dl)).store(dsb + r * bk + c * L);
                                }
                            }
                        });
                        for_chunks(dhv, [&]<std::size_t CH>(std::size_t d0) {
                            outer_update<CH>(dva + j0 * dhp + d0, dhp, pb, dob + d0, dhp, nk);
                            outer_update<CH>(dka + j0 * dhp + d0, dhp, dsb, qb + d0, dhp, nk);
                            rank_update<CH>(dqb + d0, dhp, nullptr, dsb, bk, 1, kp + j0 * dhp + d0, dhp, nk);
                        });
                    }
                    for (std::size_t r = 0; r < nr; ++r) {
                        float* dqi = dq.at(b, h, i0 + r);
                        for (std::size_t d = 0; d < dh; ++d) dqi[d] = dqb[r * dhp + d] * scale;
                    }
                }
                for (std::size_t j = 0; j < s.Tk; ++j) {
                    float* dkj = dk.at(b, h, j);
                    float* dvj = dv.at(b, h, j);
                    for (std::size_t d = 0; d < dh; ++d) {
                        dkj[d] = dka[j * dhp + d];
                        dvj[d] = dva[j * dhp + d];
                    }
                }
            }
        }
    }
};

// Threading over (b, h) pairs. tasks_for: 1 (the whole call on the caller) unless the default
// pool has threads to share and the call is worth it. Every pair then runs as a B = 1, H = 1
// problem on views moved to it, which is the same computation the loop over (b, h) does.
inline std::size_t tasks_for(const attention_shape& s) {
    const std::size_t pairs = s.B * s.H, threads = default_thread_pool().size();
    if (threads == 1 || pairs < 2) return 1;
    const double macs = 2.0 * double(s.Tq) * double(s.Tk) * double(s.Dh) * double(pairs);
    return macs < double(parallel_min_macs) ? 1 : std::min(threads, pairs);
}
template <class T>
strided4<T> head_view(strided4<T> x, std::size_t b, std::size_t h) noexcept {
    return {x.data ? x.at(b, h, 0) : nullptr, x.sb, x.sh, x.st};
}
// The mask of batch row b alone (its (B, Tk) arrays start at row b).
inline attention_mask batch_mask(const attention_mask& m, std::size_t b, std::size_t Tk) noexcept {
    attention_mask r = m;
    if (r.ar_flags) r.ar_flags += b * Tk;
    if (r.key_valid) r.key_valid += b * Tk;
    if (r.cum) r.cum += b * Tk;
    return r;
}
// The one check a task could fail (a supplied prefix-LM cum that decreases), made on the caller
// before the pairs are shared out, with key_limits' message.
inline void check_cum(const char* what, const attention_shape& s, const attention_mask& m) {
    if (m.kind != mask_kind::prefix_lm || !m.cum) return;
    for (std::size_t b = 0; b < s.B; ++b) {
        const std::int32_t* cum = m.cum + b * s.Tk;
        for (std::size_t t = 1; t < s.Tk; ++t)
            VLAT_CHECK(cum[t] >= cum[t - 1], what << ": prefix_lm cum decreases at batch " << b << ", token " << t
                                                  << " (" << cum[t - 1] << " -> " << cum[t] << ")");
    }
}
// f(b, h, sub_shape, sub_mask) for every pair, over `tasks` contiguous ranges of pairs.
template <class F>
void for_each_pair(const attention_shape& s, const attention_mask& m, std::size_t tasks, F&& f) {
    const std::size_t pairs = s.B * s.H;
    const attention_shape one{1, 1, s.Tq, s.Tk, s.Dh};
    default_thread_pool().run(tasks, [&](std::size_t t) {
        for (std::size_t p = pairs * t / tasks; p < pairs * (t + 1) / tasks; ++p) {
            const std::size_t b = p / s.H, h = p % s.H;
            f(b, h, one, batch_mask(m, b, s.Tk));
        }
    });
}

// Runtime Dh -> compile-time kernel width.
template <class Abi, class F>
void dispatch_dh(std::size_t dh, F&& f) {
    using V = simd::vec<float, Abi>;
    switch (dh) {
        case 32: f(fused<V, 32>{}); break;
        case 64: f(fused<V, 64>{}); break;
        case 128: f(fused<V, 128>{}); break;
        default: f(fused<V, 0>{}); break;
    }
}

}  // namespace detail::attn

// The fused kernels for an explicit ABI (tests run every available ABI; the entry points below use
// the native one).
namespace detail::attn {
// call(kern, shape, mask, b, h) once on the whole problem (b = h = 0: the views unmoved) when it
// stays on one thread, else once per (b, h) pair over the pool, with a B = 1, H = 1 shape.
template <class Abi, class Call>
void dispatch_pairs(const char* what, const attention_shape& s, const attention_mask& m, Call&& call) {
    const std::size_t tasks = tasks_for(s);
    if (tasks > 1) check_cum(what, s, m);
    dispatch_dh<Abi>(s.Dh, [&](auto kern) {
        if (tasks == 1) {
            call(kern, s, m, 0, 0);
            return;
        }
        for_each_pair(s, m, tasks, [&](std::size_t b, std::size_t h, const attention_shape& one,
                                       const attention_mask& mb) { call(kern, one, mb, b, h); });
    });
}
}  // namespace detail::attn

template <class Abi>
void attention_forward_fused(const attention_shape& s, strided4<const float> q, strided4<const float> k,
                             strided4<const float> v, strided4<float> o, float* lse, const attention_mask& m,
                             float scale) {
    detail::attn::check_operands("attention_forward", s, m);
    detail::attn::check_data("attention_forward", s, q.data, k.data, v.data, o.data);
    if (s.B * s.H * s.Tq == 0) return;
    using detail::attn::head_view;
    detail::attn::dispatch_pairs<Abi>("attention_forward", s, m, [&](auto& kern, const attention_shape& ss,
                                                                     const attention_mask& mm, std::size_t b, std::size_t h) {
        kern.forward(ss, head_view(q, b, h), head_view(k, b, h), head_view(v, b, h), head_view(o, b, h),
                     lse ? lse + (b * s.H + h) * s.Tq : nullptr, mm, scale);
    });
}

template <class Abi>
void attention_backward_fused(const attention_shape& s, strided4<const float> q, strided4<const float> k,
                              strided4<const float> v, strided4<const float> o, const float* lse,
                              strided4<const float> dout, strided4<float> dq, strided4<float> dk, strided4<float> dv,
                              const attention_mask& m, float scale) {
    detail::attn::check_operands("attention_backward", s, m);
    VLAT_CHECK(lse != nullptr || s.B * s.H * s.Tq == 0, "attention_backward: lse (B, H, Tq) is null");
    if (s.B * s.H * s.Tk == 0 && s.B * s.H * s.Tq == 0) return;
    using detail::attn::head_view;
    detail::attn::dispatch_pairs<Abi>("attention_backward", s, m, [&](auto& kern, const attention_shape& ss,
                                                                      const attention_mask& mm, std::size_t b, std::size_t h) {
        kern.backward(ss, head_view(q, b, h), head_view(k, b, h), head_view(v, b, h), head_view(o, b, h),
                      lse ? lse + (b * s.H + h) * s.Tq : nullptr, head_view(dout, b, h), head_view(dq, b, h),
                      head_view(dk, b, h), head_view(dv, b, h), mm, scale);
    });
}

// VLAT_EXTERN_KERNELS (opt-in, as for the GEMM engine in kernels/gemm.hpp): the fused kernels of
// the native ABI are compiled once, in the TU that includes vlat/kernels/instantiate.hpp.
#if defined(VLAT_EXTERN_KERNELS)
extern template void attention_forward_fused<simd::abi::native>(const attention_shape&, strided4<const float>,
                                                                 strided4<const float>, strided4<const float>,
                                                                 strided4<float>, float*, const attention_mask&, float);
extern template void attention_backward_fused<simd::abi::native>(const attention_shape&, strided4<const float>,
                                                                  strided4<const float>, strided4<const float>,
                                                                  strided4<const float>, const float*,
                                                                  strided4<const float>, strided4<float>,
                                                                  strided4<float>, strided4<float>,
                                                                  const attention_mask&, float);
#endif

// q (B, H, Tq, Dh), k and v (B, H, Tk, Dh) -> o (B, H, Tq, Dh), lse (B, H, Tq) (may be null).
inline void attention_forward(const attention_shape& s, strided4<const float> q, strided4<const float> k,
                              strided4<const float> v, strided4<float> o, float* lse, const attention_mask& m,
                              float scale) {
    attention_forward_fused<simd::abi::native>(s, q, k, v, o, lse, m, scale);
}

// dout (B, H, Tq, Dh) -> dq (B, H, Tq, Dh), dk and dv (B, H, Tk, Dh), all OVERWRITTEN; o and lse
// come from attention_forward on the same inputs.
inline void attention_backward(const attention_shape& s, strided4<const float> q, strided4<const float> k,
                               strided4<const float> v, strided4<const float> o, const float* lse,
                               strided4<const float> dout, strided4<float> dq, strided4<float> dk, strided4<float> dv,
                               const attention_mask& m, float scale) {
    attention_backward_fused<simd::abi::native>(s, q, k, v, o, lse, dout, dq, dk, dv, m, scale);
}

}  // namespace vlat::kernels
