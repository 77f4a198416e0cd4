// Must NOT compile with VLAT_SHOULD_FAIL_TO_BUILD: a column slice past the static width.
#include "vlat/core/tensor.hpp"

int main() {
    float s[8] = {};
    vlat::matrix_view<float, 4> m(s, 2);
#ifdef VLAT_SHOULD_FAIL_TO_BUILD
    auto c = m.cols_slice<2, 3>();  // columns [2, 5) of 4
#else
    auto c = m.cols_slice<1, 3>();
#endif
    return static_cast<int>(c.rows()) - 2;
}
