// Must NOT compile with VLAT_SHOULD_FAIL_TO_BUILD: linear<8, 16> feeds 16 features into a layer
// that takes 15. The error names the junction: width_check<0, 16, 15>.
#include "vlat/layers/linear.hpp"
#include "vlat/layers/sequential.hpp"

#ifdef VLAT_SHOULD_FAIL_TO_BUILD
using net = vlat::sequential<vlat::linear<8, 16>, vlat::linear<15, 2>>;
#else
using net = vlat::sequential<vlat::linear<8, 16>, vlat::linear<16, 2>>;
#endif

int main() {
    net n;
    return static_cast<int>(vlat::count_params(n)) == 8 * 16 + 16 + 16 * 2 + 2 ? 0 : 1;
}
