// consumer_app -- uses vlat only through #include <vlat/vlat.hpp>, the way a downstream program
// does, and exits non-zero when anything it checks is off.
#include <vlat/vlat.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <span>
#include <string>

#define STR2(x) #x
#define STR(x) STR2(x)

int main() {
    int failures = 0;
    auto expect = [&](bool ok, const char* what) {
        if (!ok) {
            std::fprintf(stderr, "consumer_app: FAILED: %s\n", what);
            ++failures;
        }
    };

    const std::string version = STR(VLAT_VERSION_MAJOR) "." STR(VLAT_VERSION_MINOR) "." STR(VLAT_VERSION_PATCH);
#ifdef VLAT_EXPECTED_VERSION
    expect(version == VLAT_EXPECTED_VERSION, "header version equals the package version");
#endif

    // A dot product through the SIMD kernel against a plain double loop.
    vlat::rng r(42);
    vlat::tensor<float, 37> a(3), b(3);
    r.fill_normal(a.span());
    r.fill_normal(b.span());
    double ref = 0;
    for (std::size_t i = 0; i < a.size(); ++i) ref += double(a.data()[i]) * double(b.data()[i]);
    const float d = vlat::kernels::dot(a.data(), b.data(), a.size());
    // 111 products of unit normals in float: error far below 1e-4 of the ~sqrt(111) magnitude.
    expect(std::fabs(d - ref) < 1e-4 * (1.0 + std::fabs(ref)), "kernels::dot matches a double loop");

    // A GEMM (C = A B^T, the Linear layout) and one attention head against double loops: with
    // VLAT_EXTERN_KERNELS these link against the kernels compiled once in instances.cpp.
    constexpr std::size_t M = 5, N = 7, K = 9, T = 3, Dh = 4;
    float A[M * K], B[N * K], C[M * N];
    r.fill_normal(std::span<float>(A));
    r.fill_normal(std::span<float>(B));
    vlat::kernels::gemm(vlat::kernels::transpose::no, vlat::kernels::transpose::yes, M, N, K, 1.f, A, K, B, K, 0.f,
                        C, N);
    double gemm_err = 0;
    for (std::size_t i = 0; i < M; ++i)
        for (std::size_t j = 0; j < N; ++j) {
            double s = 0;
            for (std::size_t p = 0; p < K; ++p) s += double(A[i * K + p]) * double(B[j * K + p]);
            gemm_err = std::max(gemm_err, std::fabs(s - C[i * N + j]));
        }
    expect(gemm_err < 1e-4, "kernels::gemm matches a double loop");

    float q[T * Dh], kv[T * Dh], o[T * Dh], lse[T];
    r.fill_normal(std::span<float>(q));
    r.fill_normal(std::span<float>(kv));
    const vlat::kernels::attention_shape shape{1, 1, T, T, Dh};
    const float scale = 0.5f;
    vlat::kernels::attention_forward(shape, {q, T * Dh, T * Dh, Dh}, {kv, T * Dh, T * Dh, Dh},
                                     {kv, T * Dh, T * Dh, Dh}, {o, T * Dh, T * Dh, Dh}, lse,
                                     vlat::kernels::attention_mask{}, scale);
    double attn_err = 0;
    for (std::size_t i = 0; i < T; ++i) {
        double w[T], z = 0;
        for (std::size_t j = 0; j < T; ++j) {
            double s = 0;
            for (std::size_t d = 0; d < Dh; ++d) s += double(q[i * Dh + d]) * double(kv[j * Dh + d]);
            w[j] = std::exp(scale * s);
            z += w[j];
        }
        for (std::size_t d = 0; d < Dh; ++d) {
            double y = 0;
            for (std::size_t j = 0; j < T; ++j) y += w[j] / z * double(kv[j * Dh + d]);
            attn_err = std::max(attn_err, std::fabs(y - o[i * Dh + d]));
        }
    }
    expect(attn_err < 1e-5, "kernels::attention_forward matches softmax(q k^T scale) v in double");

    // Workspace views and the error path a user relies on.
    vlat::workspace ws(4096, vlat::workspace::growth::fixed);
    auto m = ws.alloc_matrix<float, 16>(8);
    expect(m.rows() == 8 && m.ld() == 16, "workspace::alloc_matrix shape");
    bool threw = false;
    try {
        (void)ws.alloc<float>(1 << 20);
    } catch (const vlat::error& e) {
        threw = std::string(e.what()).find("requested 4194304 bytes") != std::string::npos;
    }
    expect(threw, "fixed workspace overflow raises vlat::error naming the request");

    std::printf("vlat %s, simd abi %s, dot %.6f (ref %.6f), %s\n", version.c_str(),
                vlat::simd::abi::name(vlat::simd::abi::native{}), double(d), ref, failures ? "FAILED" : "ok");
    return failures ? 1 : 0;
}
