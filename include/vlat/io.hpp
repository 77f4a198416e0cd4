// vlat/io.hpp -- safetensors read/write, model load/save by parameter names, checkpoints.
#pragma once
#include "vlat/io/file.hpp"
#include "vlat/io/lock.hpp"
#include "vlat/io/deflate.hpp"
#include "vlat/io/float16.hpp"
#include "vlat/io/json.hpp"
#include "vlat/io/safetensors.hpp"
#include "vlat/io/params.hpp"
#include "vlat/io/checkpoint.hpp"
