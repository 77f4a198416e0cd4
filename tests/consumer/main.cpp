// consumer_app -- uses vlat only through #include <vlat/vlat.hpp>, the way a downstream program
// does, and exits non-zero when anything it checks is off.
#include <vlat/vlat.hpp>

#include <cmath>
#include <cstdio>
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
