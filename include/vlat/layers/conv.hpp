// vlat/layers/conv.hpp -- convolutions as im2col + GEMM.
//
// patch_embedding<C, H, W, P, D>: ViT patchify, torch Conv2d(C, D, kernel_size=P, stride=P):
//   y[b, t, d] = bias[d] + sum_{c,ky,kx} weight[d, c, ky, kx] * img[b, c, py P + ky, px P + kx],
//   t = py (W/P) + px (row-major patch order, torch's flatten(2).transpose(1, 2)).
//   Images are (B, C*H*W) rows in torch's CHW order, or HWC (what a renderer writes) with
//   image_layout::hwc. Names "proj.weight" (D, C, P, P), "proj.bias" (D) as timm's PatchEmbed.
// conv1d<In, Out, K, Stride, Padding, Causal>: torch.nn.Conv1d on channels-last sequences:
//   y[b, t, o] = bias[o] + sum_{i,k} weight[o, i, k] * x[b, t Stride + k - pad_left, i]
//   with zeros outside [0, T); pad_left = pad_right = Padding, or pad_left = K - 1, pad_right = 0
//   when Causal (output t sees inputs <= t Stride). T_out = (T + pad_left + pad_right - K) / Stride + 1.
//   Names "weight" (Out, In, K), "bias" (Out) as torch.
// init() draws torch's default U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weight and bias.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>

#include "vlat/core/assert.hpp"
#include "vlat/core/param.hpp"
#include "vlat/core/rng.hpp"
#include "vlat/core/tensor.hpp"
#include "vlat/core/workspace.hpp"
#include "vlat/kernels/gemm.hpp"
#include "vlat/kernels/reduce.hpp"
#include "vlat/layers/common.hpp"

namespace vlat {

enum class image_layout : std::uint8_t { chw, hwc };

template <std::size_t C, std::size_t H, std::size_t W, std::size_t P, std::size_t D, image_layout Layout = image_layout::chw>
struct patch_embedding {
    static_assert(C > 0 && P > 0 && D > 0, "patch_embedding: channels, patch and width must be > 0");
    static_assert(H % P == 0 && W % P == 0, "patch_embedding: image height and width must be multiples of the patch size");
    using scalar = float;
    static constexpr std::size_t in_dim = C * H * W;   // one image per row
    static constexpr std::size_t out_dim = D;          // one token per patch per row
    static constexpr std::size_t patch_dim = C * P * P;
    static constexpr std::size_t n_patches = (H / P) * (W / P);

    struct conv_params {
        param<float, D, C, P, P> weight;  // (D, C, P, P)
        param<float, D> bias;             // (D)
        template <class F>
        void visit_params(F&& f) {
            f("weight", weight);
            f("bias", bias);
        }
        template <class F>
        void visit_params(F&& f) const {
            f("weight", weight);
            f("bias", bias);
        }
    } proj;

    struct cache {
        matrix_view<const float, patch_dim> cols;  // (B*T, C P P) patches, workspace
    };

    void init(rng& r) {
        const float bound = 1.f / std::sqrt(float(patch_dim));
        fill_uniform(proj.weight, r, bound);
        fill_uniform(proj.bias, r, bound);
    }

    // Flat index of pixel (c, y, x) within one image.
    static constexpr std::size_t pixel(std::size_t c, std::size_t y, std::size_t x) noexcept {
        return Layout == image_layout::chw ? (c * H + y) * W + x : (y * W + x) * C + c;
    }

    // img: (B, C*H*W) -> y: (B*n_patches, D). Overwrites y.
    void forward(matrix_view<const float, in_dim> img, matrix_view<float, D> y, cache& c, workspace& ws) const {
        VLAT_CHECK(y.rows() == img.rows() * n_patches, "patch_embedding: y has " << y.rows() << " rows, expected "
                                                           << img.rows() << " images x " << n_patches << " patches");
        auto cols = ws.alloc_matrix<float, patch_dim>(y.rows());
        for (std::size_t b = 0; b < img.rows(); ++b)
            for (std::size_t py = 0; py < H / P; ++py)
                for (std::size_t px = 0; px < W / P; ++px) {
                    float* row = cols.row(b * n_patches + py * (W / P) + px);
                    for (std::size_t ch = 0; ch < C; ++ch)
                        for (std::size_t ky = 0; ky < P; ++ky)
                            for (std::size_t kx = 0; kx < P; ++kx)
                                row[(ch * P + ky) * P + kx] = img(b, pixel(ch, py * P + ky, px * P + kx));
                }
        kernels::gemm_nt(cols, weight_matrix(), y, 0.f, 1.f, proj.bias.value.data());  // y = cols W^T + b
        c.cols = cols;
    }

    // dy: (B*n_patches, D) -> dimg: (B, C*H*W). Overwrites dimg (skipped without data);
    // ACCUMULATES into proj.weight.grad, proj.bias.grad.
    void backward(const cache& c, matrix_view<const float, D> dy, matrix_view<float, in_dim> dimg, workspace& ws) {
        check_same_rows(c.cols, dy, "patch_embedding::backward cached patches vs dy");
        if (!proj.weight.frozen)
            kernels::gemm_tn(dy, c.cols, matrix_view<float, patch_dim>(proj.weight.grad.data(), D), 1.f);
        if (!proj.bias.frozen) kernels::sum_rows_acc(dy, proj.bias.grad.data());
        if (!wanted(dimg)) return;
        workspace_scope scope(ws);
        auto dcols = ws.alloc_matrix<float, patch_dim>(dy.rows());
        kernels::gemm_nn(dy, weight_matrix(), dcols);
        // Patches tile the image without overlap, so the scatter is a permutation.
        for (std::size_t b = 0; b < dimg.rows(); ++b)
            for (std::size_t py = 0; py < H / P; ++py)
                for (std::size_t px = 0; px < W / P; ++px) {
                    const float* row = dcols.row(b * n_patches + py * (W / P) + px);
                    for (std::size_t ch = 0; ch < C; ++ch)
                        for (std::size_t ky = 0; ky < P; ++ky)
                            for (std::size_t kx = 0; kx < P; ++kx)
                                dimg(b, pixel(ch, py * P + ky, px * P + kx)) = row[(ch * P + ky) * P + kx];
                }
    }

    template <class F>
    void visit_params(F&& f) {
        visit_prefixed("proj", proj, f);
    }
    template <class F>
    void visit_params(F&& f) const {
        visit_prefixed("proj", proj, f);
    }

private:
    matrix_view<const float, patch_dim> weight_matrix() const { return {proj.weight.value.data(), D}; }
};

template <std::size_t In, std::size_t Out, std::size_t K, std::size_t Stride = 1, std::size_t Padding = 0, bool Causal = false>
struct conv1d {
    static_assert(In > 0 && Out > 0 && K > 0 && Stride > 0, "conv1d: channels, kernel and stride must be > 0");
    static_assert(!Causal || Padding == 0, "conv1d: a causal convolution pads K - 1 on the left; leave Padding = 0");
    using scalar = float;
    static constexpr std::size_t in_dim = In;
    static constexpr std::size_t out_dim = Out;
    static constexpr std::size_t kernel_size = K, stride = Stride;
    static constexpr std::size_t pad_left = Causal ? K - 1 : Padding, pad_right = Causal ? 0 : Padding;
    static constexpr std::size_t col_dim = In * K;

    param<float, Out, In, K> weight;  // (Out, In, K)
    param<float, Out> bias;           // (Out)

    struct cache {
        matrix_view<const float, col_dim> cols;  // (B*T_out, In K), workspace
        std::size_t batch = 1, tokens = 0;       // input sequence length T
    };

    static std::size_t out_tokens(std::size_t T) {
        VLAT_CHECK(T + pad_left + pad_right >= K, "conv1d: sequence of " << T << " is shorter than the kernel " << K
                                                                         << " after padding");
        return (T + pad_left + pad_right - K) / Stride + 1;
    }

    void init(rng& r) {
        const float bound = 1.f / std::sqrt(float(col_dim));
        fill_uniform(weight, r, bound);
        fill_uniform(bias, r, bound);
    }

    // x: (B*T, In) -> y: (B*T_out, Out). Overwrites y.
    void forward(matrix_view<const float, In> x, std::size_t batch, matrix_view<float, Out> y, cache& c, workspace& ws) const {
        VLAT_CHECK(batch > 0 && x.rows() % batch == 0, "conv1d: " << x.rows() << " rows are not a multiple of batch " << batch);
        const std::size_t T = x.rows() / batch, To = out_tokens(T);
        VLAT_CHECK(y.rows() == batch * To, "conv1d: y has " << y.rows() << " rows, expected " << batch << " x " << To);
        auto cols = ws.alloc_matrix<float, col_dim>(batch * To);
        for (std::size_t b = 0; b < batch; ++b)
            for (std::size_t t = 0; t < To; ++t) {
                float* row = cols.row(b * To + t);
                for (std::size_t i = 0; i < In; ++i)
                    for (std::size_t k = 0; k < K; ++k) {
                        const std::ptrdiff_t s = std::ptrdiff_t(t * Stride + k) - std::ptrdiff_t(pad_left);
                        row[i * K + k] = (s >= 0 && std::size_t(s) < T) ? x(b * T + std::size_t(s), i) : 0.f;
                    }
            }
        kernels::gemm_nt(cols, weight_matrix(), y, 0.f, 1.f, bias.value.data());  // y = cols W^T + b
        c = {cols, batch, T};
    }

    // dy: (B*T_out, Out) -> dx: (B*T, In). Overwrites dx (skipped without data); ACCUMULATES
    // into weight.grad, bias.grad.
    void backward(const cache& c, matrix_view<const float, Out> dy, matrix_view<float, In> dx, workspace& ws) {
        check_same_rows(c.cols, dy, "conv1d::backward cached columns vs dy");
        if (!weight.frozen) kernels::gemm_tn(dy, c.cols, matrix_view<float, col_dim>(weight.grad.data(), Out), 1.f);
        if (!bias.frozen) kernels::sum_rows_acc(dy, bias.grad.data());
        if (!wanted(dx)) return;
        VLAT_CHECK(dx.rows() == c.batch * c.tokens, "conv1d::backward: dx has " << dx.rows() << " rows, expected "
                                                                                 << c.batch * c.tokens);
        workspace_scope scope(ws);
        const std::size_t T = c.tokens, To = dy.rows() / c.batch;
        auto dcols = ws.alloc_matrix<float, col_dim>(dy.rows());
        kernels::gemm_nn(dy, weight_matrix(), dcols);
        for (std::size_t r = 0; r < dx.rows(); ++r)
            for (std::size_t i = 0; i < In; ++i) dx(r, i) = 0.f;
        for (std::size_t b = 0; b < c.batch; ++b)
            for (std::size_t t = 0; t < To; ++t) {
                const float* row = dcols.row(b * To + t);
                for (std::size_t i = 0; i < In; ++i)
                    for (std::size_t k = 0; k < K; ++k) {
                        const std::ptrdiff_t s = std::ptrdiff_t(t * Stride + k) - std::ptrdiff_t(pad_left);
                        if (s >= 0 && std::size_t(s) < T) dx(b * T + std::size_t(s), i) += row[i * K + k];
                    }
            }
    }

    template <class F>
    void visit_params(F&& f) {
        f("weight", weight);
        f("bias", bias);
    }
    template <class F>
    void visit_params(F&& f) const {
        f("weight", weight);
        f("bias", bias);
    }

private:
    matrix_view<const float, col_dim> weight_matrix() const { return {weight.value.data(), Out}; }
};

}  // namespace vlat
