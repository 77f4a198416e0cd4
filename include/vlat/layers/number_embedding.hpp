// vlat/layers/number_embedding.hpp -- embeddings of real numbers for number-aware heads.
//
// fourier_number_embedding<D> (FoNE, Zhou et al. 2025; KevinZhoutianyi/FoNE FNE.py):
//   x -> [cos(2 pi x / T), sin(2 pi x / T)] for T = b 10^j, j = -frac_digits .. int_digits - 1,
//   b in bases; interleaved (cos, sin) per period, digits least significant first, bases inner,
//   zero-padded to D; computed in double. Base 10 gives one period per digit; bases {2, 5} (the
//   VLA projector's choice) recover each digit mod 2 and mod 5 (CRT). Upstream maps the value 0
//   to the zero vector (its padding convention): zero_is_padding, off by default because 0 is a
//   real action value.
//   digit_logits() scores digit d of position j by the per-digit pattern [cos(2 pi d / b),
//   sin(2 pi d / b)]_b (upstream's decoding matrix); decode() takes, least significant digit
//   first, the nearest pattern shifted by the already-decoded lower digits, which recovers every
//   number in range exactly. Numbers are recovered modulo 10^int_digits (negative x wraps).
// xval_embedding<V, D> (xVal, Golkar et al. 2023; PolymathicAI/xVal numformer.py): the token
//   embedding scaled by the number it stands for, y = E[id] * value (value 1 for non-number
//   tokens). xval_number_head<D, Hidden> is its number head, an MLP D -> Hidden -> 1 (GELU).
//   xval_log_encode / xval_log_decode are the FoNE repo's variant: sign(x) s log(1 + |x|) with
//   s = 5 / log(1 + max_num), and its inverse.
// xval_number_embedding<N, D> (xVal's input side for a fixed vector of N numbers, e.g. the
//   proprio state): every number is one [NUM] token, its embedding the shared learned [NUM]
//   embedding scaled by the value, plus a learned embedding of which number it is:
//     y[b N + i] = v[b, i] * num_embed + slot_embed[i]
//   numformer.py builds x = token_embed([NUM]) * x_num + position_embed; slot_embed is the
//   position part of the N number slots. Values are expected pre-normalized (xVal: about
//   [-5, 5]). init() draws both from N(0, 0.02^2), the backbone's scale for token tables and
//   positions, so the value-carrying and the slot part start at equal scale as in numformer.py
//   (there both are nn.Embedding at N(0, 1)): after a LayerNorm the value survives as the
//   direction between the two.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>
#include <utility>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/core/concepts.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/layers/common.hpp"
#include "vlat/layers/embedding.hpp"
#include "vlat/layers/mlp.hpp"

namespace vlat {

struct fone_config {
    std::vector<int> bases{10};
    int int_digits = 5;   // digits 10^0 .. 10^(int_digits - 1)
    int frac_digits = 5;  // digits 10^-1 .. 10^-frac_digits
    bool zero_is_padding = false;
};

template <std::size_t D>
struct fourier_number_embedding {
    using scalar = float;
    static constexpr std::size_t out_dim = D;

    fourier_number_embedding() : fourier_number_embedding(fone_config{}) {}
    explicit fourier_number_embedding(fone_config cfg) : cfg_(std::move(cfg)) {
        VLAT_CHECK(!cfg_.bases.empty(), "fourier_number_embedding: no bases");
        for (int b : cfg_.bases) VLAT_CHECK(b >= 2 && 10 % b == 0, "fourier_number_embedding: base " << b << " does not divide 10");
        VLAT_CHECK(cfg_.int_digits >= 0 && cfg_.frac_digits >= 0 && cfg_.int_digits + cfg_.frac_digits > 0,
                   "fourier_number_embedding: digit range " << cfg_.int_digits << " + " << cfg_.frac_digits << " is empty");
        for (int j = -cfg_.frac_digits; j < cfg_.int_digits; ++j)
            for (int b : cfg_.bases) periods_.push_back(double(b) * std::pow(10.0, j));
        VLAT_CHECK(2 * periods_.size() <= D, "fourier_number_embedding: " << periods_.size() << " periods need "
                                                 << 2 * periods_.size() << " dims, width is " << D);
    }

    const fone_config& config() const noexcept { return cfg_; }
    const std::vector<double>& periods() const noexcept { return periods_; }
    std::size_t n_digits() const noexcept { return std::size_t(cfg_.int_digits + cfg_.frac_digits); }
    std::size_t dims_per_digit() const noexcept { return 2 * cfg_.bases.size(); }

    struct cache {
        std::span<const float> x;
    };

    // x: (N) -> y: (N, D). Overwrites y.
    void forward(std::span<const float> x, matrix_view<float, D> y, cache& c, workspace&) const {
        VLAT_CHECK(x.size() == y.rows(), "fourier_number_embedding: " << x.size() << " values but y has " << y.rows() << " rows");
        for (std::size_t n = 0; n < x.size(); ++n) encode(double(x[n]), y.row(n));
        c.x = x;
    }
    // One value into D floats.
    void encode(double x, float* out) const {
        for (std::size_t j = 0; j < D; ++j) out[j] = 0.f;
        if (cfg_.zero_is_padding && x == 0.0) return;
        for (std::size_t k = 0; k < periods_.size(); ++k) {
            const double a = 2.0 * pi * x / periods_[k];
            out[2 * k] = static_cast<float>(std::cos(a));
            out[2 * k + 1] = static_cast<float>(std::sin(a));
        }
    }
    // dy: (N, D) -> dx: (N). Overwrites dx: dx = sum_k (2 pi / T_k) (-dy_cos sin + dy_sin cos).
    void backward(const cache& c, matrix_view<const float, D> dy, std::span<float> dx, workspace&) const {
        if (dx.empty()) return;
        VLAT_CHECK(dx.size() == c.x.size(), "fourier_number_embedding::backward: dx has " << dx.size() << " entries, x " << c.x.size());
        for (std::size_t n = 0; n < c.x.size(); ++n) {
            double s = 0;
            if (!(cfg_.zero_is_padding && c.x[n] == 0.f))
                for (std::size_t k = 0; k < periods_.size(); ++k) {
                    const double w = 2.0 * pi / periods_[k], a = w * double(c.x[n]);
                    s += w * (-double(dy(n, 2 * k)) * std::sin(a) + double(dy(n, 2 * k + 1)) * std::cos(a));
                }
            dx[n] = static_cast<float>(s);
        }
    }

    // Scores of the 10 values of digit `digit` (0 = least significant, i.e. 10^-frac_digits) of
    // an embedding emb (D): logits[d] = sum_b emb_cos_b cos(2 pi (d + shift) / b) + emb_sin_b sin(...).
    // shift = 0 is upstream's decoding matrix.
    void digit_logits(const float* emb, std::size_t digit, double* logits, double shift = 0.0) const {
        VLAT_CHECK(digit < n_digits(), "fourier_number_embedding: digit " << digit << " of " << n_digits());
        const float* e = emb + digit * dims_per_digit();
        for (int d = 0; d < 10; ++d) {
            double s = 0;
            for (std::size_t i = 0; i < cfg_.bases.size(); ++i) {
                const double a = 2.0 * pi * (double(d) + shift) / double(cfg_.bases[i]);
                s += double(e[2 * i]) * std::cos(a) + double(e[2 * i + 1]) * std::sin(a);
            }
            logits[d] = s;
        }
    }
    // Nearest-pattern decoding, least significant digit first; see the file header.
    double decode(const float* emb) const {
        double lower = 0;  // value of the decoded lower digits, in units of the current digit
        double value = 0;
        for (std::size_t k = 0; k < n_digits(); ++k) {
            double logits[10];
            digit_logits(emb, k, logits, lower);
            int best = 0;
            for (int d = 1; d < 10; ++d)
                if (logits[d] > logits[best]) best = d;
            const int j = int(k) - cfg_.frac_digits;
            value += best * std::pow(10.0, j);
            lower = (best + lower) / 10.0;
        }
        return value;
    }

    template <class F>
    void visit_params(F&&) const {}

private:
    static constexpr double pi = 3.14159265358979323846;
    fone_config cfg_;
    std::vector<double> periods_;
};

template <std::size_t V, std::size_t D>
struct xval_embedding {
    using scalar = float;
    static constexpr std::size_t vocab_size = V;
    static constexpr std::size_t out_dim = D;

    embedding<V, D> token;  // "weight" (V, D)

    struct cache {
        typename embedding<V, D>::cache e;
        std::span<const float> values;
        matrix_view<const float, D> rows;  // (N, D) unscaled embeddings
    };

    void init(rng& r) { token.init(r); }

    // ids: (N), values: (N) (1 for non-number tokens) -> y: (N, D). Overwrites y.
    void forward(std::span<const std::int32_t> ids, std::span<const float> values, matrix_view<float, D> y, cache& c,
                 workspace& ws) const {
        VLAT_CHECK(values.size() == ids.size(), "xval_embedding: " << ids.size() << " ids but " << values.size() << " values");
        auto e = ws.alloc_matrix<float, D>(ids.size());
        token.forward(ids, e, c.e, ws);
        for (std::size_t n = 0; n < ids.size(); ++n)
            for (std::size_t j = 0; j < D; ++j) y(n, j) = e(n, j) * values[n];
        c.values = values;
        c.rows = e;
    }
    // dy: (N, D) -> dvalues: (N) (overwritten; empty = not needed). ACCUMULATES value * dy into
    // the embedding rows.
    void backward(const cache& c, matrix_view<const float, D> dy, std::span<float> dvalues, workspace& ws) {
        workspace_scope scope(ws);
        auto de = ws.alloc_matrix<float, D>(dy.rows());
        for (std::size_t n = 0; n < dy.rows(); ++n) {
            double s = 0;
            for (std::size_t j = 0; j < D; ++j) {
                de(n, j) = dy(n, j) * c.values[n];
                s += double(dy(n, j)) * c.rows(n, j);
            }
            if (!dvalues.empty()) dvalues[n] = static_cast<float>(s);
        }
        token.backward(c.e, de, ws);
    }

    template <class F>
    void visit_params(F&& f) {
        token.visit_params(f);
    }
    template <class F>
    void visit_params(F&& f) const {
        token.visit_params(f);
    }
};

template <std::size_t N, std::size_t D>
struct xval_number_embedding {
    static_assert(N > 0 && D > 0, "xval_number_embedding: number of values and width must be > 0");
    using scalar = float;
    static constexpr std::size_t n_values = N;
    static constexpr std::size_t in_dim = N;  // one sample's N numbers per input row
    static constexpr std::size_t out_dim = D;  // one token per number: N output rows per input row

    param<float, D> num_embed;      // (D) the [NUM] embedding
    param<float, N, D> slot_embed;  // (N, D) which number, one row per slot

    struct cache {
        matrix_view<const float, N> v;  // (B, N), kept alive by the caller
    };

    void init(rng& r) {
        r.fill_normal(num_embed.value.span(), 0.f, 0.02f);
        r.fill_normal(slot_embed.value.span(), 0.f, 0.02f);
    }

    // v: (B, N) -> y: (B*N, D). Overwrites y.
    void forward(matrix_view<const float, N> v, matrix_view<float, D> y, cache& c, workspace&) const {
        VLAT_CHECK(y.rows() == v.rows() * N, "xval_number_embedding::forward: values (" << v.rows() << ", " << N << ") give "
                                                 << v.rows() * N << " tokens but y has " << y.rows() << " rows");
        const float* e = num_embed.value.data();
        for (std::size_t b = 0; b < v.rows(); ++b)
            for (std::size_t i = 0; i < N; ++i) {
                const float x = v(b, i);
                const float* p = slot_embed.value.data() + i * D;
                float* out = y.row(b * N + i);
                for (std::size_t j = 0; j < D; ++j) out[j] = x * e[j] + p[j];
            }
        c.v = v;
    }
    // dy: (B*N, D) -> dv: (B, N). Overwrites dv (skipped when dv has no data):
    // dv[b, i] = <dy[b N + i], num_embed>. ACCUMULATES num_embed.grad += sum v[b, i] dy[b N + i]
    // and slot_embed.grad[i] += sum_b dy[b N + i] unless frozen.
    void backward(const cache& c, matrix_view<const float, D> dy, matrix_view<float, N> dv, workspace&) {
        const std::size_t B = c.v.rows();
        VLAT_CHECK(dy.rows() == B * N, "xval_number_embedding::backward: dy has " << dy.rows() << " rows, the cached values ("
                                           << B << ", " << N << ") gave " << B * N << " tokens");
        const bool want_dv = wanted(dv);
        if (want_dv)
            VLAT_CHECK(dv.rows() == B, "xval_number_embedding::backward: dv has " << dv.rows() << " rows, the cached values " << B);
        const float* e = num_embed.value.data();
        for (std::size_t b = 0; b < B; ++b)
            for (std::size_t i = 0; i < N; ++i) {
                const float* d = dy.row(b * N + i);
                const float x = c.v(b, i);
                if (!num_embed.frozen) {
                    float* ge = num_embed.grad.data();
                    for (std::size_t j = 0; j < D; ++j) ge[j] += x * d[j];
                }
                if (!slot_embed.frozen) {
                    float* gp = slot_embed.grad.data() + i * D;
                    for (std::size_t j = 0; j < D; ++j) gp[j] += d[j];
                }
                if (want_dv) {
                    double s = 0;
                    for (std::size_t j = 0; j < D; ++j) s += double(d[j]) * e[j];
                    dv(b, i) = static_cast<float>(s);
                }
            }
    }

    template <class F>
    void visit_params(F&& f) {
        f("num_embed", num_embed);
        f("slot_embed", slot_embed);
    }
    template <class F>
    void visit_params(F&& f) const {
        f("num_embed", num_embed);
        f("slot_embed", slot_embed);
    }
};

static_assert(trainable<xval_number_embedding<8, 16>>);

// xVal's number head: D -> Hidden -> 1 with GELU (numformer.py num_head).
template <std::size_t D, std::size_t Hidden>
using xval_number_head = mlp<D, Hidden, 1, gelu_erf>;

inline double xval_log_scale(double max_num) { return 5.0 / std::log1p(max_num); }
inline double xval_log_encode(double x, double max_num) {
    return (x < 0 ? -1.0 : 1.0) * xval_log_scale(max_num) * std::log1p(std::fabs(x));
}
inline double xval_log_decode(double y, double max_num) {
    return (y < 0 ? -1.0 : 1.0) * std::expm1(std::fabs(y) / xval_log_scale(max_num));
}

}  // namespace vlat
