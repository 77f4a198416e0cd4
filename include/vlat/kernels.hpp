// vlat/kernels.hpp -- module umbrella: the compute core (GEMM, attention, elementwise, SIMD).
#pragma once
#include "vlat/kernels/activation.hpp"
#include "vlat/kernels/attention.hpp"
#include "vlat/kernels/codebook.hpp"
#include "vlat/kernels/dot.hpp"
#include "vlat/kernels/gemm.hpp"
#include "vlat/kernels/norm.hpp"
#include "vlat/kernels/optim.hpp"
#include "vlat/kernels/reduce.hpp"
#include "vlat/kernels/simd/vec.hpp"
#include "vlat/kernels/softmax.hpp"
