// The strict JSON parser and writer behind safetensors headers and checkpoint configs.
#include <catch2/catch.hpp>

#include <cmath>
#include <string>

#include "vlat/io/json.hpp"

using Catch::Matchers::Contains;
namespace json = vlat::io::json;

TEST_CASE("json: values, escapes and unicode", "[io]") {
    const auto v = json::parse(R"( {"a": [1, -2.5e3, true, false, null], "s": "q\"\\\/\b\f\n\r\t\u00e9\ud83d\ude00", "o": {}} )");
    REQUIRE(v.is_object());
    const auto& a = v.at("a").as_array();
    CHECK(a[0].as_u64() == 1);
    CHECK(a[1].as_double() == -2500.0);
    CHECK(a[2].as_bool());
    CHECK_FALSE(a[3].as_bool());
    CHECK(a[4].is_null());
    CHECK(v.at("s").as_string() == "q\"\\/\b\f\n\r\t\xC3\xA9\xF0\x9F\x98\x80");
    CHECK(v.at("o").size() == 0);
    CHECK(v.find("missing") == nullptr);
    CHECK_THROWS_WITH(v.at("missing"), Contains("missing key 'missing'"));
    CHECK_THROWS_WITH(v.at("s").as_u64(), Contains("expected a non-negative integer, got string"));
    CHECK(v.at("a").offset() == 7);
}

TEST_CASE("json: unsigned integers are exact to 2^64 - 1", "[io]") {
    CHECK(json::parse("18446744073709551615").as_u64() == 18446744073709551615ull);
    CHECK_FALSE(json::parse("18446744073709551616").is_u64());
    CHECK_FALSE(json::parse("-0").is_u64());
    CHECK_FALSE(json::parse("1.0").is_u64());
    CHECK_FALSE(json::parse("1e2").is_u64());
    CHECK(json::parse("0").is_u64());
    CHECK(std::isinf(json::parse("1e400").as_double()));
    CHECK(json::parse("-1e-400").as_double() == 0.0);
    CHECK(std::signbit(json::parse("-1e-400").as_double()));
}

TEST_CASE("json: dump round-trips and keeps member order", "[io]") {
    auto o = json::value::make_object();
    o.set("z", json::value::make_number(0.1));
    o.set("a", json::value::make_string("line\nquote\" ctl\x01"));
    auto arr = json::value::make_array();
    arr.push_back(json::value::make_number(std::int64_t(-3)));
    arr.push_back(json::value::make_bool(true));
    o.set("arr", arr);
    o.set("z", json::value::make_number(std::uint64_t(7)));  // replaces, keeps position
    const std::string s = o.dump();
    CHECK(s == R"({"z":7,"a":"line\nquote\" ctl\u0001","arr":[-3,true]})");
    CHECK(json::parse(s).dump() == s);
    CHECK(json::value::make_number(0.1).dump() == "0.1");  // shortest round-trip form
    CHECK(json::parse(json::value::make_number(1e300).dump()).as_double() == 1e300);
    CHECK_THROWS_WITH(json::value::make_number(HUGE_VAL), Contains("non-finite"));
}

TEST_CASE("json: strictness", "[io]") {
    json::parse_options deep;
    deep.max_depth = 2;
    CHECK_NOTHROW(json::parse("[[1]]", deep));
    CHECK_THROWS_WITH(json::parse("[[[1]]]", deep), Contains("nesting too deep (limit 2) at byte 2"));
    CHECK_THROWS_WITH(json::parse(R"({"a":1,"a":2})"), Contains("duplicate key 'a' at byte 7"));
    CHECK_THROWS_WITH(json::parse("[1,]"), Contains("unexpected character ']' at byte 3"));
    CHECK_THROWS_WITH(json::parse("01"), Contains("leading zero"));
    CHECK_THROWS_WITH(json::parse("1."), Contains("expected digits after '.'"));
    CHECK_THROWS_WITH(json::parse("\"\\x\""), Contains("invalid escape \\'x'"));
    CHECK_THROWS_WITH(json::parse("\"\\udc00\""), Contains("lone low surrogate"));
    CHECK_THROWS_WITH(json::parse("\"abc"), Contains("unterminated string at byte 0"));
    CHECK_THROWS_WITH(json::parse("tru"), Contains("invalid literal"));
    CHECK_THROWS_WITH(json::parse(""), Contains("unexpected end of input"));
    CHECK_THROWS_WITH(json::parse("\"\xFF\""), Contains("is not valid UTF-8 at byte 1"));
    json::parse_options base;
    base.base_offset = 100;
    base.what = "config";
    CHECK_THROWS_WITH(json::parse("{]", base), Contains("invalid config: expected a string key at byte 101"));
    // Deep input with the default limit fails cleanly instead of overflowing the stack.
    CHECK_THROWS_WITH(json::parse(std::string(100000, '[')), Contains("nesting too deep (limit 64)"));
}

namespace {

// Records a walk's events as text: {k:...}, [..], scalars as kind=text@offset.
struct event_log {
    std::string out;
    void begin_object(std::size_t at) { out += "{@" + std::to_string(at) + " "; }
    void end_object() { out += "} "; }
    void begin_array(std::size_t at) { out += "[@" + std::to_string(at) + " "; }
    void end_array() { out += "] "; }
    void key(std::string_view k, std::size_t at) { out += "key=" + std::string(k) + "@" + std::to_string(at) + " "; }
    void scalar(json::kind k, std::string_view text, std::size_t at) {
        out += std::string(json::kind_name(k)) + "=" + std::string(text) + "@" + std::to_string(at) + " ";
    }
};

}  // namespace

TEST_CASE("json: the event walk reports values in order with absolute offsets and escapes resolved", "[io]") {
    json::parse_options po;
    po.base_offset = 10;
    event_log log;
    json::parser(R"({"a\u0062":[1,"x\n",true],"c":{},"d":null})", po).walk(log);
    CHECK(log.out ==
          "{@10 key=ab@11 [@21 number=1@22 string=x\n@24 boolean=true@30 ] key=c@36 {@40 } key=d@43 null=null@47 } ");
    // The same errors as the tree parser, at the same offsets; events before the error were seen.
    event_log partial;
    CHECK_THROWS_WITH(json::parser(R"({"k":1,"k":2})", po).walk(partial), Contains("duplicate key 'k' at byte 17"));
    CHECK(partial.out == "{@10 key=k@11 number=1@15 ");
    // Escaped keys are compared after unescaping.
    event_log dup;
    CHECK_THROWS_WITH(json::parser(R"({"ab":1,"a\u0062":2})", json::parse_options{}).walk(dup), Contains("duplicate key 'ab' at byte 8"));
}
