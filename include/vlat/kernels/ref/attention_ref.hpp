// vlat/kernels/ref/attention_ref.hpp -- reference scaled-dot-product attention (llm.c style loops,
// double accumulation): the oracle for kernels/attention.hpp; never deleted.
#pragma once

#include <cmath>
#include <cstddef>
#include <limits>
#include <vector>

#include "vlat/kernels/attention_types.hpp"

namespace vlat::kernels::ref {

// o (B, H, Tq, Dh) = softmax(scale * q k^T + mask) v; lse (B, H, Tq) = log-sum-exp of the masked,
// scaled scores (natural log), or -inf for a fully masked row (whose output is 0). lse may be null.
inline void attention_forward(const attention_shape& s, strided4<const float> q, strided4<const float> k,
                              strided4<const float> v, strided4<float> o, float* lse, const attention_mask& m,
                              float scale) {
    std::vector<double> p(s.Tk);
    for (std::size_t b = 0; b < s.B; ++b)
        for (std::size_t h = 0; h < s.H; ++h)
            for (std::size_t i = 0; i < s.Tq; ++i) {
                const float* qi = q.at(b, h, i);
                double mx = -std::numeric_limits<double>::infinity();
                for (std::size_t j = 0; j < s.Tk; ++j) {
                    if (!m.allowed(s, b, i, j)) {
                        p[j] = -std::numeric_limits<double>::infinity();
                        continue;
                    }
                    const float* kj = k.at(b, h, j);
                    double d = 0;
                    for (std::size_t c = 0; c < s.Dh; ++c) d += double(qi[c]) * double(kj[c]);
                    p[j] = d * scale;
                    if (p[j] > mx) mx = p[j];
                }
                float* oi = o.at(b, h, i);
                const std::size_t row = (b * s.H + h) * s.Tq + i;
                if (mx == -std::numeric_limits<double>::infinity()) {
                    for (std::size_t c = 0; c < s.Dh; ++c) oi[c] = 0.f;
                    if (lse) lse[row] = -std::numeric_limits<float>::infinity();
                    continue;
                }
                double z = 0;
                for (std::size_t j = 0; j < s.Tk; ++j) {
                    p[j] = std::isinf(p[j]) ? 0.0 : std::exp(p[j] - mx);
                    z += p[j];
                }
                for (std::size_t c = 0; c < s.Dh; ++c) {
                    double acc = 0;
                    for (std::size_t j = 0; j < s.Tk; ++j)
                        if (p[j] != 0.0) acc += p[j] * double(v.at(b, h, j)[c]);
                    oi[c] = static_cast<float>(acc / z);
                }
                if (lse) lse[row] = static_cast<float>(mx + std::log(z));
            }
}

// Backward: given dO (B, H, Tq, Dh), recomputes P from q, k and lse, then
//   dV = P^T dO,  dP = dO V^T,  dS = P * (dP - rowsum(dO * O)),  dQ = scale dS K,  dK = scale dS^T Q.
// OVERWRITES dq, dk, dv. lse must come from attention_forward with the same inputs.
inline void attention_backward(const attention_shape& s, strided4<const float> q, strided4<const float> k,
                               strided4<const float> v, strided4<const float> o, const float* lse,
                               strided4<const float> dout, strided4<float> dq, strided4<float> dk, strided4<float> dv,
                               const attention_mask& m, float scale) {
    for (std::size_t b = 0; b < s.B; ++b)
        for (std::size_t h = 0; h < s.H; ++h) {
            for (std::size_t j = 0; j < s.Tk; ++j)
                for (std::size_t c = 0; c < s.Dh; ++c) dk.at(b, h, j)[c] = dv.at(b, h, j)[c] = 0.f;
            std::vector<double> dkacc(s.Tk * s.Dh, 0.0), dvacc(s.Tk * s.Dh, 0.0);
            for (std::size_t i = 0; i < s.Tq; ++i) {
                const std::size_t row = (b * s.H + h) * s.Tq + i;
                float* dqi = dq.at(b, h, i);
                for (std::size_t c = 0; c < s.Dh; ++c) dqi[c] = 0.f;
                const double l = lse[row];
                if (std::isinf(l)) continue;
                const float* qi = q.at(b, h, i);
                const float* doi = dout.at(b, h, i);
                const float* oi = o.at(b, h, i);
                double delta = 0;
                for (std::size_t c = 0; c < s.Dh; ++c) delta += double(doi[c]) * double(oi[c]);
                std::vector<double> dqacc(s.Dh, 0.0);
                for (std::size_t j = 0; j < s.Tk; ++j) {
                    if (!m.allowed(s, b, i, j)) continue;
                    const float* kj = k.at(b, h, j);
                    const float* vj = v.at(b, h, j);
                    double sc = 0, dp = 0;
                    for (std::size_t c = 0; c < s.Dh; ++c) {
                        sc += double(qi[c]) * double(kj[c]);
                        dp += double(doi[c]) * double(vj[c]);
                    }
                    const double pij = std::exp(sc * scale - l);
                    const double ds = pij * (dp - delta);
                    for (std::size_t c = 0; c < s.Dh; ++c) {
                        dvacc[j * s.Dh + c] += pij * double(doi[c]);
                        dkacc[j * s.Dh + c] += scale * ds * double(qi[c]);
                        dqacc[c] += scale * ds * double(kj[c]);
                    }
                }
                for (std::size_t c = 0; c < s.Dh; ++c) dqi[c] = static_cast<float>(dqacc[c]);
            }
            for (std::size_t j = 0; j < s.Tk; ++j)
                for (std::size_t c = 0; c < s.Dh; ++c) {
                    dk.at(b, h, j)[c] = static_cast<float>(dkacc[j * s.Dh + c]);
                    dv.at(b, h, j)[c] = static_cast<float>(dvacc[j * s.Dh + c]);
                }
        }
}

}  // namespace vlat::kernels::ref
