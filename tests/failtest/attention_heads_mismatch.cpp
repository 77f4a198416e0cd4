// Must NOT compile with VLAT_SHOULD_FAIL_TO_BUILD: a width of 10 does not split into 4 heads.
#include "vlat/layers/attention.hpp"

#ifdef VLAT_SHOULD_FAIL_TO_BUILD
using attn = vlat::multi_head_attention<10, 4>;
#else
using attn = vlat::multi_head_attention<12, 4>;
#endif

int main() {
    attn a;
    return attn::head_dim == 3 && a.q_proj.weight.size() == 144 ? 0 : 1;
}
