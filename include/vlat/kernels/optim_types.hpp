// vlat/kernels/optim_types.hpp -- the coefficients of one fused optimizer step, shared by
// kernels/optim.hpp and its reference twin ref/optim_ref.hpp.
#pragma once

namespace vlat::kernels {

// One AdamW step of one tensor, every coefficient already rounded to float (torch forms them
// in double and passes float scalars): decay = 1 - lr * weight_decay, step_size = lr / (1 - b1^t),
// bc2_sqrt = sqrt(1 - b2^t).
struct adamw_coeffs {
    float decay = 1.f;
    float beta1 = 0.9f, one_minus_beta1 = 0.1f;
    float beta2 = 0.999f, one_minus_beta2 = 0.001f;
    float bc2_sqrt = 1.f, eps = 1e-8f, step_size = 1e-3f;
};

}  // namespace vlat::kernels
