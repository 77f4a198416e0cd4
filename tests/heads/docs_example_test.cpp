// The example of docs/heads.md, compiled and run.
#include <catch2/catch.hpp>

#include <cmath>

#include <vlat/heads.hpp>

TEST_CASE("docs/heads.md example runs", "[heads][docs]") {
    using namespace vlat;
    using head_t = heads::regression_head<256, 8, 7, 64>;  // cond width 256, chunk 8 x 7, query width 64

    head_t head;
    rng r(0);
    head.init(r);
    tensor<float, 256> cond(80);  // 80 backbone tokens of one sample
    tensor<float, 7> target(8), chunk(8);
    tensor<float, 256> dcond(80);
    workspace ws;

    head_t::cache c;
    const float loss = head.loss(cond.cview(), target.cview(), c, ws, r);  // L1 by default (OFT)
    head.backward(c, dcond.view(), ws);  // parameter grads +=, dcond = dloss/dcond
    ws.reset();
    head.predict(cond.cview(), chunk.view(), ws, r);

    CHECK(std::isfinite(loss));
    for (float v : chunk.span()) CHECK(std::isfinite(v));
}
