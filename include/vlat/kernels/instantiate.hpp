// vlat/kernels/instantiate.hpp -- the compiled-once kernels behind VLAT_EXTERN_KERNELS.
//
// vlat is header-only: by default every TU that calls a GEMM or the fused attention compiles the
// native-ABI kernels itself (about 6 s and 3.5 s of g++ -O2 per TU). A program may instead define
// VLAT_EXTERN_KERNELS in every one of its TUs (e.g. target_compile_definitions) and include this
// header in exactly one .cpp, compiled with the same code-generation flags (-march, -O): the headers
// then only declare those kernels (extern template) and this TU holds their one definition.
// Results are bitwise the same either way. Not included by vlat/kernels.hpp or vlat/vlat.hpp.
#pragma once

#include "vlat/kernels/attention.hpp"
#include "vlat/kernels/gemm.hpp"

namespace vlat::kernels {

template struct gemm_detail::engine<gemm_traits<simd::abi::native>>;
template void attention_forward_fused<simd::abi::native>(const attention_shape&, strided4<const float>,
                                                          strided4<const float>, strided4<const float>,
                                                          strided4<float>, float*, const attention_mask&, float);
template void attention_backward_fused<simd::abi::native>(const attention_shape&, strided4<const float>,
                                                           strided4<const float>, strided4<const float>,
                                                           strided4<const float>, const float*, strided4<const float>,
                                                           strided4<float>, strided4<float>, strided4<float>,
                                                           const attention_mask&, float);

}  // namespace vlat::kernels
