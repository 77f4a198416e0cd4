// vlat/train.hpp -- the gradient checker, losses, optimizers, schedules, clipping, freezing, EMA.
#pragma once
#include "vlat/train/ema.hpp"
#include "vlat/train/losses.hpp"
#include "vlat/train/optim.hpp"
#include "vlat/train/schedule.hpp"
#include "vlat/train/grad_check.hpp"
