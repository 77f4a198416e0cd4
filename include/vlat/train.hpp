// vlat/train.hpp -- the gradient checker, losses, optimizers, schedules, clipping, freezing, EMA,
// the training loop with its progress bar, CSV log, loss plot and resumable checkpoints, and the
// communicator interface of data-parallel training (train/mpi_comm.hpp, which needs MPI, is not
// included: include it yourself in programs that link MPI).
#pragma once
#include "vlat/train/comm.hpp"
#include "vlat/train/ema.hpp"
#include "vlat/train/grad_check.hpp"
#include "vlat/train/log_plot.hpp"
#include "vlat/train/losses.hpp"
#include "vlat/train/optim.hpp"
#include "vlat/train/progress.hpp"
#include "vlat/train/schedule.hpp"
#include "vlat/train/tokenizer_training.hpp"
#include "vlat/train/trainer.hpp"
