// A file the writer produced loads in PyTorch: torch 1.13 has no safetensors module, so a short
// Python reader parses the header with json and builds tensors with torch.frombuffer. Skipped
// (with a message) when Debian's /usr/bin/python3 cannot import torch.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

#include <unistd.h>

#include "vlat/io/safetensors.hpp"

namespace {
const char* reader_py = R"PY(
import json, struct, sys
try:
    import torch
except ImportError:
    print('no-torch')
    sys.exit(0)
data = open(sys.argv[1], 'rb').read()
n = struct.unpack('<Q', data[:8])[0]
header = json.loads(data[8:8 + n])
assert header['__metadata__'] == {'format': 'pt', 'note': 'caf\u00e9'}, header['__metadata__']
body = data[8 + n:]
dt = {'F32': torch.float32, 'F16': torch.float16, 'BF16': torch.bfloat16}
t = {}
for name, info in header.items():
    if name == '__metadata__':
        continue
    b, e = info['data_offsets']
    x = torch.frombuffer(bytearray(body[b:e]), dtype=dt[info['dtype']]) if e > b else torch.empty(0, dtype=dt[info['dtype']])
    t[name] = x.reshape(info['shape'])
w = t['linear.weight']
assert w.shape == (3, 4) and w.dtype == torch.float32
assert torch.equal(w, torch.arange(12, dtype=torch.float32).reshape(3, 4) * 0.25 - 1.5)
s = t['scalar']
assert s.shape == () and s.item() == -7.0
assert t['empty'].shape == (2, 0)
assert torch.equal(t['half'].float(), torch.tensor([1.0, -2.0, 0.5]))
lin = torch.nn.Linear(4, 3)
lin.load_state_dict({'weight': w, 'bias': t['linear.bias']})
y = lin(torch.ones(1, 4))
assert abs(y[0, 0].item() - (w[0].sum() + t['linear.bias'][0]).item()) < 1e-6
print('torch-ok', len(t))
)PY";
}  // namespace

TEST_CASE("pytorch interop: a written file loads in torch via a json + frombuffer reader", "[io]") {
    vlat::io::safetensors_writer w;
    std::vector<float> wt(12), bias{0.5f, -0.5f, 2.f};
    for (std::size_t i = 0; i < wt.size(); ++i) wt[i] = float(i) * 0.25f - 1.5f;
    const float scalar = -7.f;
    const std::uint16_t half[3] = {0x3C00, 0xC000, 0x3800};
    w.add("linear.weight", {3, 4}, wt.data());
    w.add("linear.bias", {3}, bias.data());
    w.add("scalar", {}, &scalar);
    w.add("empty", {2, 0}, nullptr);
    w.add_raw("half", vlat::io::dtype::F16, {3}, half, sizeof half);
    w.set_metadata("format", "pt");
    w.set_metadata("note", "caf\xC3\xA9");
    const std::string base = "/tmp/vlat_io_torch_" + std::to_string(::getpid());
    const std::string path = base + ".safetensors", script = base + ".py", out = base + ".out";
    w.write(path);
    std::ofstream(script) << reader_py;
    const int rc = std::system(("/usr/bin/python3 " + script + " " + path + " > " + out + " 2>&1").c_str());
    std::ifstream in(out);
    const std::string log((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    INFO("python output:\n" << log);
    if (log.find("no-torch") != std::string::npos || ::access("/usr/bin/python3", X_OK) != 0) {
        WARN("skipped: /usr/bin/python3 cannot import torch (install python3-torch to run this check)");
    } else {
        CHECK(rc == 0);
        CHECK(log.find("torch-ok 5") != std::string::npos);
    }
    std::remove(path.c_str());
    std::remove(script.c_str());
    std::remove(out.c_str());
}
