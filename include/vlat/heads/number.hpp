// vlat/heads/number.hpp -- continuous values through number heads: xVal and FoNE.
//
// Both read one slot per (chunk step c, action dim a), C * A slots, through learned queries.
//
// xval_head (Golkar et al. 2023; PolymathicAI/xVal numformer.py): a scalar number head,
//   MLP d -> hidden -> 1 per [NUM] slot, trained with MSE on the (pre-normalized) value; the
//   value is read directly: a = num_head(h). Actions are already normalized to [-1, 1], inside
//   xVal's recommended [-5, 5].
//
// fone_head (Zhou et al. 2025, FoNE; KevinZhoutianyi/FoNE FNE.py): the value is shifted to
//   u = clip(a, -1, 1) + 1 in [0, 2] and written with IntDigits integer and FracDigits fractional
//   decimal digits of round(u 10^FracDigits). For digit j the decoder emits 2 features per base b
//   (cos and sin components); digit logits are the features projected on the unit circle:
//     logit_j(d) = sum_b f_j,b,cos cos(2 pi d / b) + f_j,b,sin sin(2 pi d / b),  d = 0..9
//   (FoNE's decode M[:, d] = [cos(2 pi d / b), sin(2 pi d / b)]). Loss: per-digit 10-way CE,
//   summed over digits, averaged over slots. Decode: argmax digit per position,
//   a = sum_j d_j 10^(j - FracDigits) - 1. Bases: {10} (FoNE main.py) by default; {2, 5}
//   (the VLA projector) recovers d mod 10 from d mod 2 and d mod 5.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <numbers>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/heads/common.hpp"
#include "vlat/layers/mlp.hpp"

namespace vlat::heads {

template <std::size_t CondDim, std::size_t C, std::size_t A, std::size_t Width = 64,
          class Decoder = mlp<Width, 2 * Width, 1, gelu_erf>, class Trunk = pooled_trunk>
struct xval_head {
    static_assert(Decoder::in_dim == Width && Decoder::out_dim == 1, "xval_head: the number head maps width -> 1");
    using scalar = float;
    static constexpr std::size_t chunk_len = C;
    static constexpr std::size_t action_dim = A;
    static constexpr std::size_t cond_dim = CondDim;
    using network = slot_network<CondDim, C * A, Width, Decoder, Trunk>;

    network net;

    struct cache {
        typename network::cache net;
        const float* dpred = nullptr;  // (B * C * A), workspace
        std::size_t n = 0;
    };

    void init(rng& r) { net.init(r); }
    template <class F>
    void visit_params(F&& f) {
        net.visit_params(f);
    }

    float loss(matrix_view<const float, CondDim> cond, matrix_view<const float, A> target, cache& c, workspace& ws,
               rng&) const {
        const auto bd = head_batch(cond.rows(), target.rows(), C, "xval_head::loss");
        const std::size_t n = bd.B * C * A;
        auto pred = ws.alloc_matrix<float, 1>(n);
        net.forward(cond, bd, pred, c.net, ws);
        float* t = ws.alloc<float>(n);
        copy_rows(target, t);
        float* d = ws.alloc<float>(n);
        c.dpred = d;
        c.n = n;
        return regression_loss(regression_loss_kind::mse, {pred.data(), n}, {t, n}, {d, n});
    }
    void backward(const cache& c, matrix_view<float, CondDim> dcond, workspace& ws, float scale = 1.f) {
        workspace_scope scope(ws);
        auto d = ws.alloc_matrix<float, 1>(c.n);
        for (std::size_t i = 0; i < c.n; ++i) d.data()[i] = scale * c.dpred[i];
        net.backward(c.net, d, dcond, ws);
    }
    void predict(matrix_view<const float, CondDim> cond, matrix_view<float, A> chunk, workspace& ws, rng&) const {
        const auto bd = head_batch(cond.rows(), chunk.rows(), C, "xval_head::predict");
        workspace_scope scope(ws);
        auto pred = ws.alloc_matrix<float, 1>(bd.B * C * A);
        typename network::cache nc;
        net.forward(cond, bd, pred, nc, ws);
        copy_rows(pred.data(), chunk);
    }
};

// FoNE digit layout: IntDigits + FracDigits digits, with the listed bases.
template <std::size_t IntDigits, std::size_t FracDigits, std::size_t... Bases>
struct fone_digits {
    static_assert(sizeof...(Bases) >= 1, "fone_digits: list at least one base (10, or 2 and 5)");
    static constexpr std::size_t int_digits = IntDigits, frac_digits = FracDigits;
    static constexpr std::size_t num_digits = IntDigits + FracDigits;
    static constexpr std::array<std::size_t, sizeof...(Bases)> bases{Bases...};
    static constexpr std::size_t features_per_digit = 2 * bases.size();
    static constexpr std::size_t features = num_digits * features_per_digit;
    static_assert(num_digits >= 1 && num_digits <= 9, "fone_digits: 1..9 digits (int32 labels)");

    // Digits of u = clip(a, -1, 1) + 1, least significant first: digit j has weight 10^(j - FracDigits).
    static std::array<std::int32_t, num_digits> encode(float a) {
        VLAT_CHECK(!std::isnan(a), "fone_digits::encode: NaN value");
        const double u = (a < -1.f ? -1.0 : (a > 1.f ? 1.0 : double(a))) + 1.0;
        auto q = static_cast<std::int64_t>(std::llround(u * std::pow(10.0, double(FracDigits))));
        std::array<std::int32_t, num_digits> d{};
        for (std::size_t j = 0; j < num_digits; ++j) {
            d[j] = static_cast<std::int32_t>(q % 10);
            q /= 10;
        }
        return d;
    }
    static float decode(const std::array<std::int32_t, num_digits>& d) {
        double v = 0;
        for (std::size_t j = num_digits; j-- > 0;) v = v * 10 + d[j];
        return static_cast<float>(v / std::pow(10.0, double(FracDigits)) - 1.0);
    }
    // M (features_per_digit, 10): row 2i = cos(2 pi d / b_i), row 2i + 1 = sin(2 pi d / b_i).
    static double basis(std::size_t row, std::size_t d) {
        const double b = double(bases[row / 2]);
        const double t = 2 * std::numbers::pi * double(d) / b;
        return row % 2 ? std::sin(t) : std::cos(t);
    }
};

template <std::size_t CondDim, std::size_t C, std::size_t A, class Digits = fone_digits<1, 3, 10>, std::size_t Width = 64,
          class Decoder = mlp<Width, 2 * Width, Digits::features, gelu_erf>, class Trunk = pooled_trunk>
struct fone_head {
    static_assert(Decoder::in_dim == Width && Decoder::out_dim == Digits::features,
                  "fone_head: the decoder must map the query width to num_digits * 2 * bases features");
    using scalar = float;
    static constexpr std::size_t chunk_len = C;
    static constexpr std::size_t action_dim = A;
    static constexpr std::size_t cond_dim = CondDim;
    static constexpr std::size_t F = Digits::features, FD = Digits::features_per_digit, ND = Digits::num_digits;
    using network = slot_network<CondDim, C * A, Width, Decoder, Trunk>;

    network net;

    struct cache {
        typename network::cache net;
        matrix_view<const float, F> dfeat;  // (B * C * A, features), workspace
    };

    void init(rng& r) { net.init(r); }
    template <class F_>
    void visit_params(F_&& f) {
        net.visit_params(f);
    }

    // logits (10) of digit j from the slot's features.
    static void digit_logits(const float* feat, std::size_t j, double* z) {
        for (std::size_t d = 0; d < 10; ++d) {
            double s = 0;
            for (std::size_t i = 0; i < FD; ++i) s += double(feat[j * FD + i]) * Digits::basis(i, d);
            z[d] = s;
        }
    }

    float loss(matrix_view<const float, CondDim> cond, matrix_view<const float, A> target, cache& c, workspace& ws,
               rng&) const {
        const auto bd = head_batch(cond.rows(), target.rows(), C, "fone_head::loss");
        const std::size_t n = bd.B * C * A;
        auto feat = ws.alloc_matrix<float, F>(n);
        net.forward(cond, bd, feat, c.net, ws);
        auto df = ws.alloc_matrix<float, F>(n);
        double total = 0;
        for (std::size_t r = 0; r < bd.B * C; ++r)
            for (std::size_t a = 0; a < A; ++a) {
                const std::size_t s = r * A + a;
                const auto lab = Digits::encode(target(r, a));
                for (std::size_t j = 0; j < ND; ++j) {
                    double z[10];
                    digit_logits(feat.row(s), j, z);
                    double mx = z[0];
                    for (double v : z) mx = v > mx ? v : mx;
                    double zs = 0;
                    for (double v : z) zs += std::exp(v - mx);
                    total += mx + std::log(zs) - z[lab[j]];
                    // dCE/dz_d = softmax_d - [d == label]; dz_d/df_i = basis(i, d).
                    for (std::size_t i = 0; i < FD; ++i) {
                        double g = 0;
                        for (std::size_t d = 0; d < 10; ++d)
                            g += (std::exp(z[d] - mx) / zs - (std::int32_t(d) == lab[j])) * Digits::basis(i, d);
                        df(s, j * FD + i) = static_cast<float>(g / double(n));
                    }
                }
            }
        c.dfeat = df;
        return static_cast<float>(total / double(n));
    }
    void backward(const cache& c, matrix_view<float, CondDim> dcond, workspace& ws, float scale = 1.f) {
        workspace_scope scope(ws);
        auto d = ws.alloc_matrix<float, F>(c.dfeat.rows());
        for (std::size_t i = 0; i < d.size(); ++i) d.data()[i] = scale * c.dfeat.data()[i];
        net.backward(c.net, d, dcond, ws);
    }
    void predict(matrix_view<const float, CondDim> cond, matrix_view<float, A> chunk, workspace& ws, rng&) const {
        const auto bd = head_batch(cond.rows(), chunk.rows(), C, "fone_head::predict");
        workspace_scope scope(ws);
        auto feat = ws.alloc_matrix<float, F>(bd.B * C * A);
        typename network::cache nc;
        net.forward(cond, bd, feat, nc, ws);
        for (std::size_t r = 0; r < bd.B * C; ++r)
            for (std::size_t a = 0; a < A; ++a) {
                std::array<std::int32_t, ND> dig{};
                for (std::size_t j = 0; j < ND; ++j) {
                    double z[10];
                    digit_logits(feat.row(r * A + a), j, z);
                    std::size_t best = 0;
                    for (std::size_t d = 1; d < 10; ++d)
                        if (z[d] > z[best]) best = d;
                    dig[j] = static_cast<std::int32_t>(best);
                }
                chunk(r, a) = Digits::decode(dig);
            }
    }
};

}  // namespace vlat::heads
