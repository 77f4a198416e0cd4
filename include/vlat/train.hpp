// vlat/train.hpp -- losses, optimizers, schedules, clipping, freezing, EMA.
#pragma once
#include "vlat/train/ema.hpp"
#include "vlat/train/losses.hpp"
#include "vlat/train/optim.hpp"
#include "vlat/train/schedule.hpp"
// The gradient checker lives with the layers (vlat/train/grad_check.hpp) and is included when present.
#if __has_include("vlat/train/grad_check.hpp")
#include "vlat/train/grad_check.hpp"
#endif
