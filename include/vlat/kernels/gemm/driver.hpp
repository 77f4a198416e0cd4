// vlat/kernels/gemm/driver.hpp -- blocked GEMM over the generic micro-kernels (Goto/BLIS scheme).
//   C (M, N) = alpha * op(A) (M, K) * op(B) (K, N) + beta * C, row-major, leading dimensions.
//
// Paths, chosen from the shape alone (never from the thread count):
//   packed   jc (nc cols) -> pc (kc) -> pack B block -> ic (mc rows) -> pack A block
//            -> ir (mr) / jr (nr), nested per gemm_traits::a_resident: tile_kernel. B micro-
//            panels are k-major (kc x nr); A panels are row-major (mr x KC) when A is not
//            transposed (a plain row copy) and k-major (kc x mr) when it is (again a copy).
//   small-M  M <= small_m and op(B) = B: A read in place, B rows read in place (outer products),
//            in (small_kb x small_nb) slices of B shared by all row chunks; one row with a wide B
//            streams whole rows of B instead (gemv_rows).
//   dot      M <= small_m and op(B) = B^T: rows of A and B are both contiguous along k, so each
//            output is a vector dot product (y = x W^T for torch's (out, in) weight layout).
//   N == 1   the transposed problem C^T = op(B)^T op(A)^T on the small-M / dot paths (GEMV).
// Threads split only the M or N extent of C (never K): every element of C is computed by the
// same sequence of operations whatever the thread count, so results are bitwise identical.
#pragma once

#include <algorithm>
#include <cstddef>
#include <cstring>
#include <numeric>
#include <utility>

#include "vlat/core/tensor.hpp"
#include "vlat/kernels/gemm/micro_kernel.hpp"
#include "vlat/kernels/gemm/traits.hpp"
#include "vlat/kernels/ref/gemm_ref.hpp"
#include "vlat/kernels/thread_pool.hpp"

namespace vlat::kernels {

// Row and column cache blocks in elements (kc is compile-time: gemm_traits<Abi>::kc).
struct gemm_blocking {
    std::size_t mc, nc;
};

namespace gemm_detail {

// Per-thread packing buffers, grown on demand: after the first call of a given size the
// kernels allocate nothing.
inline float* scratch(std::size_t slot, std::size_t n) {
    thread_local aligned_buffer<float> bufs[5];  // A block, B block, tail panel, caller copies, alpha x
    if (bufs[slot].size() < n) bufs[slot].resize(n);
    return bufs[slot].data();
}

inline std::size_t round_up(std::size_t x, std::size_t m) { return (x + m - 1) / m * m; }

// Calls f(std::integral_constant<size_t, m>) for a runtime m in [1, sizeof...(Is)].
template <class F, std::size_t... Is>
inline void dispatch_rows(std::size_t m, F&& f, std::index_sequence<Is...>) {
    (void)((m == Is + 1 ? (f(std::integral_constant<std::size_t, Is + 1>{}), true) : false) || ...);
}

// C (m, n) = beta * C; beta == 0 writes zeros without reading C.
inline void scale_c(std::size_t m, std::size_t n, float beta, float* c, std::size_t ldc) {
    for (std::size_t i = 0; i < m; ++i) {
        float* r = c + i * ldc;
        if (beta == 0.f)
            std::fill(r, r + n, 0.f);
        else if (beta != 1.f)
            for (std::size_t j = 0; j < n; ++j) r[j] *= beta;
    }
}

// C[i0..i1) x [j0..j1) += bias[j] on every row: the optional epilogue of a GEMM, run by the task
// that computed the block while it is in that core's cache (the same float adds as add_row_bias).
inline void add_bias_block(float* c, std::size_t ldc, const float* bias, std::size_t i0, std::size_t i1,
                           std::size_t j0, std::size_t j1) {
    for (std::size_t i = i0; i < i1; ++i) {
        float* __restrict r = c + i * ldc;
        for (std::size_t j = j0; j < j1; ++j) r[j] += bias[j];
    }
}

template <class Traits>
struct engine {
    using V = typename Traits::vec_type;
    static constexpr std::size_t L = V::lanes;
    static constexpr std::size_t MR = Traits::mr;
    static constexpr std::size_t NV = Traits::nr_vecs;
    static constexpr std::size_t NR = NV * L;
    static constexpr std::size_t KC = Traits::kc;  // k block, and row stride of row-major packed A panels
    // Inner loop order: true keeps one (mr x kc) A panel in L1 and streams the B block from L2
    // (for tiles whose kc x nr B panel exceeds L1); false keeps the B panel in L1 (BLIS order).
    static constexpr bool a_resident = Traits::a_resident;
    static_assert(Traits::nr == NR, "gemm_traits: nr must equal nr_vecs * lanes");
    static_assert(MR * NV + NV + 1 <= 32, "gemm_traits: the mr x nr_vecs tile does not fit a register file");

    // Small-M tiles: rows per chunk and vectors per row that fill acc_regs accumulators.
    static constexpr std::size_t SM = std::min<std::size_t>(8, Traits::acc_regs / 2);
    static constexpr std::size_t small_nv(std::size_t mr) {
        return std::clamp<std::size_t>(Traits::acc_regs / mr, 1, 8);
    }
    // Column block shared by all row chunks: a common multiple of every chunk's panel width, so
    // no panel is cut short inside the matrix (nr = small_nv(mr) * L for mr = 1..SM).
    static constexpr std::size_t small_nb_vecs() {
        std::size_t l = 1;
        for (std::size_t mr = 1; mr <= SM; ++mr) l = std::lcm(l, small_nv(mr));
        return l;
    }
    static constexpr std::size_t small_nb = small_nb_vecs() * L;
    // k block of the small-M path: small_kb, or small_kb_far when B's rows are a page or more
    // apart. Then the only prefetch is the tile's own, 16 rows ahead, and the first 16 rows of
    // every tile go without it. At M = 8 and 16 with N = 1024 (Zen 5, docs/kernels.md) 512-row
    // tiles ran 2-8% faster than 128-row ones; at N = 256 128 rows stayed the faster choice.
    static constexpr std::size_t small_kb = 128, small_kb_far = 512, far_ld = 4096 / sizeof(float);
    // One row with N >= gemv_min_n: gemv_rows, gemv_r whole rows of B per pass. On the Zen 5
    // guest (docs/kernels.md) the (small_kb x 128) column tiles ran at 67-108 GB/s for N = 768 ...
    // 2048, where a tile's rows are 3-8 KiB apart, against 79-115 GB/s for 8 streamed rows; at
    // N = 256 and 512 the tiles were 1-6% faster. 16 rows per pass were 5-33% slower than 8.
    static constexpr std::size_t gemv_r = 8, gemv_min_n = 768;
    // Dot tiles: up to dot_m rows; MR x NR accumulators fill whole vectors of sums
    // (reduce_add_lanes), at most acc_regs of them.
    static constexpr std::size_t DM = Traits::dot_m;
    static constexpr std::size_t dot_nr(std::size_t mr) {
        const std::size_t t = Traits::acc_regs >= L ? Traits::acc_regs / L * L : Traits::acc_regs;
        // One row (GEMV): 8 weight rows at a time; 16 concurrent row streams measured ~15%
        // slower at K = 1024 with the weights in L2 (AVX-512).
        return mr == 1 ? std::min<std::size_t>(8, t) : std::max<std::size_t>(1, t / mr);
    }
    static constexpr std::size_t dot_nb = 96;
    // Threads split the dot path's columns (M <= 16, y = x W^T) on multiples of dot_split, so
    // that two threads get near-equal halves of a 256-wide layer; a tile cut at the boundary is
    // an edge tile, whose elements see the same operations as in a full one.
    static constexpr std::size_t dot_split = 16;

    // ---------------------------------------------------------------------------------------
    // Packing. A block rows [i0, i0 + m), k [p0, p0 + k) -> ceil(m / MR) panels; rows past m are 0.
    static void pack_a(bool ta, const float* A, std::size_t lda, std::size_t i0, std::size_t m, std::size_t p0,
                       std::size_t k, float* dst) {
        for (std::size_t r = 0; r < m; r += MR, dst += MR * KC) {
            const std::size_t mr = std::min(MR, m - r);
            if (!ta) {  // row-major panel (MR x KC): row copies
                for (std::size_t i = 0; i < mr; ++i) std::memcpy(dst + i * KC, A + (i0 + r + i) * lda + p0, k * sizeof(float));
                for (std::size_t i = mr; i < MR; ++i) std::memset(dst + i * KC, 0, k * sizeof(float));
            } else {  // k-major panel (k x MR): A stored (K, M), op(A)(i, p) = A[p * lda + i]
                for (std::size_t p = 0; p < k; ++p) {
                    const float* s = A + (p0 + p) * lda + i0 + r;
                    float* d = dst + p * MR;
                    for (std::size_t i = 0; i < mr; ++i) d[i] = s[i];
                    for (std::size_t i = mr; i < MR; ++i) d[i] = 0.f;
                }
            }
        }
    }
    // B block k [p0, p0 + k), cols [j0, j0 + n) -> ceil(n / NR) k-major panels (k x NR); cols past n are 0.
    static void pack_b(bool tb, const float* B, std::size_t ldb, std::size_t p0, std::size_t k, std::size_t j0,
                       std::size_t n, float* dst) {
        for (std::size_t s = 0; s < n; s += NR, dst += NR * k) {
            const std::size_t nr = std::min(NR, n - s);
            if (!tb) {
                for (std::size_t p = 0; p < k; ++p) {
                    const float* src = B + (p0 + p) * ldb + j0 + s;
                    float* d = dst + p * NR;
                    if (nr == NR) {
                        for (std::size_t v = 0; v < NV; ++v) V::loadu(src + v * L).storeu(d + v * L);
                    } else {
                        for (std::size_t j = 0; j < nr; ++j) d[j] = src[j];
                        for (std::size_t j = nr; j < NR; ++j) d[j] = 0.f;
                    }
                }
            } else {  // B stored (N, K): op(B)(p, j) = B[j * ldb + p]; L x L blocks, transposed in registers
                for (std::size_t g = 0; g < NR; g += L) {
                    const std::size_t w = g < nr ? std::min(L, nr - g) : 0;  // valid columns in this group
                    const float* src0 = B + (j0 + s + g) * ldb + p0;
                    std::size_t p = 0;
                    if (w == L) {  // whole blocks: L rows loaded straight into registers
                        for (; p + L <= k; p += L) {
                            V blk[L];
#pragma GCC unroll 16
                            for (std::size_t q = 0; q < L; ++q) blk[q] = V::loadu(src0 + q * ldb + p);
                            simd::transpose_lanes(blk);
#pragma GCC unroll 16
                            for (std::size_t q = 0; q < L; ++q) blk[q].storeu(dst + (p + q) * NR + g);
                        }
                    }
                    for (; p < k; p += L) {  // edge blocks: fewer valid columns (w) or k values (t)
                        const std::size_t t = std::min(L, k - p);
                        V blk[L];
                        for (std::size_t q = 0; q < L; ++q) {
                            const float* src = src0 + q * ldb + p;
                            blk[q] = q >= w ? V::zero() : t == L ? V::loadu(src) : V::load_partial(src, t);
                        }
                        simd::transpose_lanes(blk);
                        for (std::size_t q = 0; q < t; ++q) blk[q].storeu(dst + (p + q) * NR + g);
                    }
                }
            }
        }
    }

    // ---------------------------------------------------------------------------------------
    // Packed path on the sub-block C[i0:i1, j0:j1] (all of K).
    template <bool TA>
    static void packed_block(bool tb, std::size_t K, float alpha, const float* A, std::size_t lda, const float* B,
                             std::size_t ldb, float beta, float* C, std::size_t ldc, std::size_t i0, std::size_t i1,
                             std::size_t j0, std::size_t j1, const gemm_blocking& bk) {
        const std::size_t mc_max = round_up(std::min(bk.mc, i1 - i0), MR);
        const std::size_t nc_max = round_up(std::min(bk.nc, j1 - j0), NR);
        float* abuf = scratch(0, mc_max * KC);
        float* bbuf = scratch(1, nc_max * KC);
        // a(i, p) in a packed panel: row-major (stride KC) or k-major (stride MR).
        constexpr std::size_t a_rs = TA ? 1 : KC, a_cs = TA ? MR : 1;
        for (std::size_t jc = j0; jc < j1; jc += bk.nc) {
            const std::size_t nc = std::min(bk.nc, j1 - jc);
            for (std::size_t pc = 0; pc < K; pc += KC) {
                const std::size_t kc = std::min(KC, K - pc);
                const float beta_k = pc == 0 ? beta : 1.f;
                pack_b(tb, B, ldb, pc, kc, jc, nc, bbuf);
                for (std::size_t ic = i0; ic < i1; ic += bk.mc) {
                    const std::size_t mc = std::min(bk.mc, i1 - ic);
                    pack_a(TA, A, lda, ic, mc, pc, kc, abuf);
                    // One tile; the last panel of a block may hold fewer than MR rows, and runs on
                    // a tile of exactly that many (each accumulator is its own FMA chain over k,
                    // so the result does not depend on the tile height; M = 80 would otherwise
                    // spend 4 of its 84 computed rows on padding).
                    const auto tile = [&](std::size_t ir, std::size_t jr) {
                        const std::size_t m = std::min(MR, mc - ir), n = std::min(NR, nc - jr);
                        const float* ap = abuf + ir * KC;
                        const float* bp = bbuf + jr * kc;
                        float* cp = C + (ic + ir) * ldc + jc + jr;
                        if (m == MR) {
                            tile_kernel<V, MR, NV>(kc, ap, a_rs, a_cs, bp, NR, cp, ldc, m, n, alpha, beta_k);
                            return;
                        }
                        dispatch_rows(m, [&](auto mr_c) {
                            constexpr std::size_t mr = decltype(mr_c)::value;
                            tile_kernel<V, mr, NV>(kc, ap, a_rs, a_cs, bp, NR, cp, ldc, m, n, alpha, beta_k);
                        }, std::make_index_sequence<MR - 1>{});
                    };
                    if constexpr (a_resident) {
                        for (std::size_t ir = 0; ir < mc; ir += MR)
                            for (std::size_t jr = 0; jr < nc; jr += NR) tile(ir, jr);
                    } else {
                        for (std::size_t jr = 0; jr < nc; jr += NR)
                            for (std::size_t ir = 0; ir < mc; ir += MR) tile(ir, jr);
                    }
                }
            }
        }
    }

    // ---------------------------------------------------------------------------------------
    // Small-M path, op(B) = B (K, N) read in place: columns [j0, j1), all M rows.
    // a(i, p) = A[i * a_rs + p * a_cs].
    static void small_m_block(std::size_t M, std::size_t N, std::size_t K, float alpha, const float* A,
                              std::size_t a_rs, std::size_t a_cs, const float* B, std::size_t ldb, float beta,
                              float* C, std::size_t ldc, std::size_t j0, std::size_t j1) {
        if (M == 1 && N >= gemv_min_n) {
            const float* x = A;
            if (alpha != 1.f || a_cs != 1) {
                float* t = scratch(4, K);
                for (std::size_t p = 0; p < K; ++p) t[p] = alpha * A[p * a_cs];
                x = t;
            }
            gemv_rows<V, gemv_r>(K, j1 - j0, x, B + j0, ldb, beta, C + j0);
            return;
        }
        // k blocks of skb rows: the (skb x small_nb) slice of B stays in L2 for every row
        // chunk, and successive panels walk each B row upwards inside its page (streamer-friendly).
        for (std::size_t jb = j0; jb < j1; jb += small_nb) {
            const std::size_t je = std::min(j1, jb + small_nb);
            const std::size_t skb = ldb >= far_ld ? small_kb_far : small_kb;
            for (std::size_t pb = 0; pb < K; pb += skb) {
                const std::size_t kb = std::min(skb, K - pb);
                const float beta_k = pb == 0 ? beta : 1.f;
                const float* bk = B + pb * ldb;
                for (std::size_t r = 0; r < M; r += SM) {
                    dispatch_rows(std::min(SM, M - r), [&](auto mr_c) {
                        constexpr std::size_t mr = decltype(mr_c)::value;
                        constexpr std::size_t nv = small_nv(mr), nr = nv * L;
                        const float* a = A + r * a_rs + pb * a_cs;
                        for (std::size_t j = jb; j < je; j += nr) {
                            const std::size_t n = std::min(nr, je - j);
                            float* c = C + r * ldc + j;
                            if (j + nr <= N) {
                                tile_kernel<V, mr, nv, 16>(kb, a, a_rs, a_cs, bk + j, ldb, c, ldc, mr, n, alpha, beta_k);
                            } else {  // global N tail: w < nr columns on a tile of ceil(w / L) vectors
                                const std::size_t w = N - j, tv = (w + L - 1) / L;
                                dispatch_rows(tv, [&](auto tv_c) {
                                    constexpr std::size_t tnv = decltype(tv_c)::value, tnr = tnv * L;
                                    if (w == tnr) {  // whole vectors: B read in place
                                        tile_kernel<V, mr, tnv, 16>(kb, a, a_rs, a_cs, bk + j, ldb, c, ldc, mr, w, alpha, beta_k);
                                        return;
                                    }
                                    float* t = scratch(2, kb * tnr);  // the last vector zero-padded
                                    for (std::size_t p = 0; p < kb; ++p) {
                                        for (std::size_t q = 0; q < w; ++q) t[p * tnr + q] = bk[p * ldb + j + q];
                                        for (std::size_t q = w; q < tnr; ++q) t[p * tnr + q] = 0.f;
                                    }
                                    tile_kernel<V, mr, tnv>(kb, a, a_rs, a_cs, t, tnr, c, ldc, mr, w, alpha, beta_k);
                                }, std::make_index_sequence<nv>{});
                            }
                        }
                    }, std::make_index_sequence<SM>{});
                }
            }
        }
    }

    // Dot path: C (M, N) = alpha * A (M, K) * Bt (N, K)^T + beta * C, columns [j0, j1);
    // C(i, j) at C[i * ldc + j * csc].
    static void dot_block(std::size_t M, std::size_t K, float alpha, const float* A, std::size_t lda,
                          const float* Bt, std::size_t ldb, float beta, float* C, std::size_t ldc, std::size_t csc,
                          std::size_t j0, std::size_t j1) {
        for (std::size_t jb = j0; jb < j1; jb += dot_nb) {
            const std::size_t je = std::min(j1, jb + dot_nb);
            for (std::size_t r = 0; r < M; r += DM) {
                dispatch_rows(std::min(DM, M - r), [&](auto mr_c) {
                    constexpr std::size_t mr = decltype(mr_c)::value;
                    constexpr std::size_t nr = dot_nr(mr);
                    for (std::size_t j = jb; j < je; j += nr)
                        dot_tile<V, mr, nr>(K, A + r * lda, lda, Bt + j * ldb, ldb, C + r * ldc + j * csc, ldc, csc,
                                            mr, std::min(nr, je - j), alpha, beta);
                }, std::make_index_sequence<DM>{});
            }
        }
    }

    // Splits [0, extent) into `parts` ranges on multiples of `unit`; part t is [lo, hi).
    static std::pair<std::size_t, std::size_t> split(std::size_t extent, std::size_t unit, std::size_t parts,
                                                     std::size_t t) {
        const std::size_t units = (extent + unit - 1) / unit;
        const std::size_t lo = units * t / parts * unit, hi = units * (t + 1) / parts * unit;
        return {std::min(lo, extent), std::min(hi, extent)};
    }

    // ---------------------------------------------------------------------------------------
    static void run(transpose ta_, transpose tb_, std::size_t M, std::size_t N, std::size_t K, float alpha,
                    const float* A, std::size_t lda, const float* B, std::size_t ldb, float beta, float* C,
                    std::size_t ldc, thread_pool& pool, const gemm_blocking& bk, const float* bias = nullptr) {
        const bool ta = ta_ == transpose::yes, tb = tb_ == transpose::yes;
        if (M == 0 || N == 0) return;
        if (K == 0 || alpha == 0.f) {
            scale_c(M, N, beta, C, ldc);
            if (bias) add_bias_block(C, ldc, bias, 0, M, 0, N);
            return;
        }
        // Threads only when each gets at least ~2^15 multiply-adds (about a microsecond).
        const double macs = double(M) * double(N) * double(K);
        constexpr double min_macs = double(kernels::parallel_min_macs);  // fewer stay on the caller
        const std::size_t want =
            macs < min_macs ? 1 : std::min<std::size_t>(pool.size(), std::size_t(macs / (min_macs / 2)));

        if (N == 1 && M > 1 && (ldc == 1 || !ta)) {
            // C^T (1, M) = b^T (1, K) op(A)^T (K, M), with b = op(B) (K, 1) made contiguous.
            const float* b = B;
            if (!tb && ldb != 1 && K > 1) {
                float* t = scratch(3, K);
                for (std::size_t p = 0; p < K; ++p) t[p] = B[p * ldb];
                b = t;
            }
            const std::size_t tasks = std::min(want, (M + dot_nb - 1) / dot_nb);
            pool.run(tasks, [&](std::size_t t) {
                // Rows [lo, hi) of C (M, 1); C[i * ldc] holds row i on both branches (ldc == 1 on the second).
                const auto [lo, hi] = split(M, ta ? small_nb : dot_nb, tasks, t);
                if (lo >= hi) return;
                if (!ta)  // op(A)^T = A^T: rows of A are the dot-product partners of b
                    dot_block(1, K, alpha, b, K, A, lda, beta, C, 0, ldc, lo, hi);
                else  // op(A)^T = A (K, M) read in place; C is contiguous (ldc == 1)
                    small_m_block(1, M, K, alpha, b, 0, 1, A, lda, beta, C, M, lo, hi);
                if (bias) add_bias_block(C, ldc, bias, lo, hi, 0, 1);
            });
            return;
        }
        if (M <= Traits::small_m) {
            if (!tb) {
                const std::size_t a_rs = ta ? 1 : lda, a_cs = ta ? lda : 1;
                const std::size_t tasks = std::min(want, (N + small_nb - 1) / small_nb);
                pool.run(tasks, [&](std::size_t t) {
                    const auto [lo, hi] = split(N, small_nb, tasks, t);
                    if (lo >= hi) return;
                    small_m_block(M, N, K, alpha, A, a_rs, a_cs, B, ldb, beta, C, ldc, lo, hi);
                    if (bias) add_bias_block(C, ldc, bias, 0, M, lo, hi);
                });
            } else {
                const float* a = A;
                std::size_t a_ld = lda;
                if (ta) {  // rows of op(A) = columns of A: copy them out once (M x K, small)
                    float* t = scratch(3, M * K);
                    for (std::size_t p = 0; p < K; ++p)
                        for (std::size_t i = 0; i < M; ++i) t[i * K + p] = A[p * lda + i];
                    a = t;
                    a_ld = K;
                }
                const std::size_t tasks = std::min(want, (N + dot_split - 1) / dot_split);
                pool.run(tasks, [&](std::size_t t) {
                    const auto [lo, hi] = split(N, dot_split, tasks, t);
                    if (lo >= hi) return;
                    dot_block(M, K, alpha, a, a_ld, B, ldb, beta, C, ldc, 1, lo, hi);
                    if (bias) add_bias_block(C, ldc, bias, 0, M, lo, hi);
                });
            }
            return;
        }
        // Packed path. Splitting M makes every task pack all of op(B), splitting N all of op(A):
        // with M <= N split N (at batch 1 each core then streams half the weights, e.g. 80 rows
        // through a 256 x 768 layer), otherwise the extent with more tiles.
        const std::size_t mt = (M + MR - 1) / MR, nt = (N + NR - 1) / NR;
        const bool split_n = M <= N ? nt >= 2 : nt >= mt;
        const std::size_t tasks = std::min(want, split_n ? nt : mt);
        pool.run(tasks, [&](std::size_t t) {
            const auto [lo, hi] = split_n ? split(N, NR, tasks, t) : split(M, MR, tasks, t);
            if (lo >= hi) return;
            const std::size_t i0 = split_n ? 0 : lo, i1 = split_n ? M : hi;
            const std::size_t j0 = split_n ? lo : 0, j1 = split_n ? hi : N;
            if (ta)
                packed_block<true>(tb, K, alpha, A, lda, B, ldb, beta, C, ldc, i0, i1, j0, j1, bk);
            else
                packed_block<false>(tb, K, alpha, A, lda, B, ldb, beta, C, ldc, i0, i1, j0, j1, bk);
            if (bias) add_bias_block(C, ldc, bias, i0, i1, j0, j1);
        });
    }
};

}  // namespace gemm_detail
}  // namespace vlat::kernels
