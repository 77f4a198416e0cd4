// Progress bar: pure formatting, and the line budget of terminal and plain output with a fake clock.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <string>

#include "vlat/train/progress.hpp"

namespace {

// Everything written to a temporary FILE*.
std::string contents(std::FILE* f) {
    std::fflush(f);
    std::rewind(f);
    std::string s;
    for (int c; (c = std::fgetc(f)) != EOF;) s += static_cast<char>(c);
    return s;
}
std::size_t count(const std::string& s, char c) {
    std::size_t n = 0;
    for (char x : s) n += x == c;
    return n;
}

}  // namespace

TEST_CASE("progress: format_eta", "[train][progress]") {
    CHECK(vlat::train::format_eta(0) == "00:00");
    CHECK(vlat::train::format_eta(59.4) == "00:59");
    CHECK(vlat::train::format_eta(59.6) == "01:00");
    CHECK(vlat::train::format_eta(151) == "02:31");
    CHECK(vlat::train::format_eta(3599) == "59:59");
    CHECK(vlat::train::format_eta(3600) == "1:00:00");
    CHECK(vlat::train::format_eta(36000 + 62) == "10:01:02");
    CHECK(vlat::train::format_eta(-1) == "--:--");
    CHECK(vlat::train::format_eta(NAN) == "--:--");
    CHECK(vlat::train::format_eta(INFINITY) == "--:--");
}

TEST_CASE("progress: format_number and format_line", "[train][progress]") {
    CHECK(vlat::train::format_number(0.0412) == "0.0412");
    CHECK(vlat::train::format_number(2.9e-4, 2) == "0.00029");
    CHECK(vlat::train::format_number(2.9e-5, 2) == "2.9e-5");
    CHECK(vlat::train::format_number(123456.0) == "1.235e5");
    CHECK(vlat::train::format_number(NAN) == "nan");

    vlat::train::progress_state s;
    s.done = 1234;
    s.total = 5000;
    s.elapsed = 50;
    s.rate = 24.7;
    s.loss = 0.0412;
    s.lr = 2.9e-5;
    s.fields = {{"acc", 0.91}};
    // ETA = 3766 / 24.7 = 152.5 s
    CHECK(vlat::train::format_line(s) == "[##........] 1234/5000 24.7 it/s loss 0.0412 lr 2.9e-5 acc 0.91 ETA 02:32 elapsed 00:50");
    CHECK(vlat::train::format_line(s, 0) == "1234/5000 24.7 it/s loss 0.0412 lr 2.9e-5 acc 0.91 ETA 02:32 elapsed 00:50");
    s.rate = 0.25;
    s.loss = NAN;
    s.lr = NAN;
    s.fields.clear();
    CHECK(vlat::train::format_line(s, 4) == "[....] 1234/5000 4.0 s/it ETA 4:11:04 elapsed 00:50");
    s.done = 5000;
    CHECK(vlat::train::format_line(s, 4) == "[####] 5000/5000 4.0 s/it ETA 00:00 elapsed 00:50");
    s.rate = 0;
    s.done = 0;
    CHECK(vlat::train::format_line(s, 0) == "0/5000 ETA --:-- elapsed 00:50");
}

TEST_CASE("progress: plain output prints a bounded number of lines", "[train][progress]") {
    std::FILE* f = std::tmpfile();
    REQUIRE(f);
    double now = 0;
    vlat::train::progress_options o;
    o.stream = f;
    o.tty = vlat::train::progress_options::tty_mode::plain;
    o.every_percent = 10;
    o.every_seconds = 30;
    o.clock = [&] { return now; };
    const std::uint64_t total = 10000;
    {
        vlat::train::progress_bar bar(total, o);
        CHECK_FALSE(bar.terminal());
        for (std::uint64_t i = 1; i <= total; ++i) {
            now += 0.001;  // 10 s in all: the time rule never fires
            bar.update(i, 1.0 / double(i), 1e-3);
        }
        bar.finish();
        CHECK(bar.lines_written() == 11);  // the first update, every 10 %, the last (= the 100 % one)
    }
    const std::string out = contents(f);
    CHECK(count(out, '\n') == 11);
    CHECK(count(out, '\r') == 0);
    CHECK(out.find("10000/10000") != std::string::npos);
    CHECK(out.find("ETA 00:00") != std::string::npos);
    std::fclose(f);

    // A slow run: the time rule adds a line every 30 s.
    std::FILE* g = std::tmpfile();
    o.stream = g;
    now = 0;
    {
        vlat::train::progress_bar bar(100, o);
        for (std::uint64_t i = 1; i <= 100; ++i) {
            now += 10;  // 1000 s in all: ~33 time-triggered lines, 10 percent ones
            bar.update(i, 0.5);
        }
        const std::size_t lines = bar.lines_written();
        CHECK(lines >= 30);
        CHECK(lines <= 1 + 1000 / 30 + 10 + 1);
    }
    std::fclose(g);
}

TEST_CASE("progress: terminal output redraws one line, rate-limited", "[train][progress]") {
    std::FILE* f = std::tmpfile();
    REQUIRE(f);
    double now = 100;
    vlat::train::progress_options o;
    o.stream = f;
    o.tty = vlat::train::progress_options::tty_mode::terminal;
    o.redraw_seconds = 0.125;  // binary fractions keep the fake clock exact
    o.loss_smoothing = 0;  // shows the last loss
    o.clock = [&] { return now; };
    {
        vlat::train::progress_bar bar(1000, o, 200);  // resumed at step 200
        CHECK(bar.terminal());
        for (std::uint64_t i = 201; i <= 1000; ++i) {
            now += 1.0 / 64;  // 12.5 s for 800 steps: 64 it/s, a redraw every 8 steps
            bar.update(i, 2.0);
            if (i == 600) bar.set_field("acc", 0.5);
        }
        CHECK(bar.lines_written() == 101);  // steps 201, 209, ..., 993, and the last
        CHECK(bar.smoothed_loss() == 2.0);
        const auto st = bar.state();
        CHECK(st.rate == 64.0);
    }
    const std::string out = contents(f);
    CHECK(count(out, '\n') == 1);  // the final newline only
    CHECK(count(out, '\r') == 101);
    CHECK(out.find("\r[##########] 1000/1000 64.0 it/s loss 2 acc 0.5 ETA 00:00 elapsed 00:13\033[K\n") != std::string::npos);
    std::fclose(f);
}

TEST_CASE("progress: smoothed loss is a bias-corrected EMA", "[train][progress]") {
    vlat::train::progress_options o;
    o.stream = nullptr;
    o.tty = vlat::train::progress_options::tty_mode::plain;
    o.loss_smoothing = 0.5;
    vlat::train::progress_bar bar(10, o);
    bar.update(1, 4.0);
    CHECK(bar.smoothed_loss() == 4.0);  // the first value exactly
    bar.update(2, 1.0);
    // (0.25 * 4 + 0.5 * 1) / 0.75 = 2
    CHECK(bar.smoothed_loss() == Approx(2.0));
    bar.update(3, NAN);  // ignored
    CHECK(bar.smoothed_loss() == Approx(2.0));
}
