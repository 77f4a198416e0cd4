// vlat/analysis.hpp -- module umbrella: ACL labels and diagnostics, linear CKA, ridge probes.
#pragma once
#include "vlat/analysis/acl.hpp"
#include "vlat/analysis/cka.hpp"
#include "vlat/analysis/probe.hpp"
#include "vlat/analysis/smoothness.hpp"
