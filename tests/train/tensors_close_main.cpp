// vlat_tensors_close A B TOL [PREFIX...] [--exclude SUBSTR]...: the two safetensors files hold the
// same tensor names, dtypes and shapes, and every value of the tensors whose names start with
// one of the PREFIXes (all tensors when none is given) and contain none of the SUBSTRs differs by
// at most TOL (absolute). Prints the five tensors
// with the largest differences; exit 0 when within TOL, 1 when not (or on a mismatch), 2 on usage.
// Used by the data-parallel ctest entries to compare a P-rank run with a one-process run.
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <string>
#include <string_view>
#include <utility>
#include <vector>
#include <algorithm>

#include "vlat/io/safetensors.hpp"

int main(int argc, char** argv) {
    if (argc < 4) {
        std::fprintf(stderr, "usage: vlat_tensors_close A.safetensors B.safetensors TOL [PREFIX...]\n");
        return 2;
    }
    try {
        const auto a = vlat::io::safetensors_view::load(argv[1]);
        const auto b = vlat::io::safetensors_view::load(argv[2]);
        const double tol = std::strtod(argv[3], nullptr);
        if (a.entries().size() != b.entries().size()) {
            std::fprintf(stderr, "%zu tensors vs %zu\n", a.entries().size(), b.entries().size());
            return 1;
        }
        std::vector<std::string> prefixes, excluded;
        for (int i = 4; i < argc; ++i) {
            const std::string arg = argv[i];
            if (arg == "--exclude" && i + 1 < argc) excluded.push_back(argv[++i]);
            else prefixes.push_back(arg);
        }
        auto selected = [&](std::string_view name) {
            if (std::any_of(excluded.begin(), excluded.end(), [&](const std::string& s) { return name.find(s) != std::string::npos; }))
                return false;
            if (prefixes.empty()) return true;
            return std::any_of(prefixes.begin(), prefixes.end(), [&](const std::string& p) { return name.rfind(p, 0) == 0; });
        };
        std::vector<std::pair<double, std::string>> per_tensor;  // (largest |A - B|, name)
        double worst = 0;
        for (const auto& e : a.entries()) {
            if (!b.contains(e.name) || !vlat::io::same_shape(b.entry(e.name).shape, e.shape) || b.entry(e.name).dt != e.dt) {
                std::fprintf(stderr, "%.*s: missing or of another dtype/shape in %s\n", int(e.name.size()), e.name.data(), argv[2]);
                return 1;
            }
            if (!selected(e.name)) continue;
            const auto x = a.to_f32(e.name), y = b.to_f32(e.name);
            double w = 0, scale = 0;
            for (std::size_t i = 0; i < x.size(); ++i) {
                const double d = std::abs(double(x[i]) - double(y[i]));
                w = std::isnan(d) ? INFINITY : std::max(w, d);
                scale = std::max(scale, std::abs(double(x[i])));
            }
            per_tensor.push_back({w, std::string(e.name) + " (largest |A| " + std::to_string(scale) + ")"});
            worst = std::max(worst, w);
        }
        std::sort(per_tensor.rbegin(), per_tensor.rend());
        std::printf("%zu tensors compared; largest |A - B| = %.3g, tolerance %.3g\n", per_tensor.size(), worst, tol);
        for (std::size_t k = 0; k < std::min<std::size_t>(5, per_tensor.size()); ++k)
            std::printf("  %.3g  %s\n", per_tensor[k].first, per_tensor[k].second.c_str());
        return worst <= tol ? 0 : 1;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "vlat_tensors_close: %s\n", e.what());
        return 1;
    }
}
