// The one TU of consumer_app (CONSUMER_EXTERN_KERNELS=ON) that holds vlat's native GEMM engine and
// fused attention kernels; every other TU is compiled with VLAT_EXTERN_KERNELS and only declares them.
#include <vlat/kernels/instantiate.hpp>
