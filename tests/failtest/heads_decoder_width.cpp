// Must NOT compile with VLAT_SHOULD_FAIL_TO_BUILD: a regression head whose decoder does not output
// the action dim ("regression_head: the decoder must map the query width to the action dim").
#include "vlat/heads/regression.hpp"

int main() {
#ifdef VLAT_SHOULD_FAIL_TO_BUILD
    vlat::heads::regression_head<8, 4, 7, 16, vlat::mlp<16, 32, 6>> h;  // decoder outputs 6, A = 7
#else
    vlat::heads::regression_head<8, 4, 7, 16, vlat::mlp<16, 32, 7>> h;
#endif
    return static_cast<int>(h.chunk_len) - 4;
}
