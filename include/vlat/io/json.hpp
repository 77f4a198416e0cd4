// vlat/io/json.hpp -- a strict RFC 8259 JSON parser and writer for safetensors headers and
// checkpoint configs.
//
// Strictness beyond the RFC, chosen so that every parser reading the same bytes agrees:
//   * duplicate keys in one object are an error ("duplicate key 'k'"), not last-wins;
//   * nesting deeper than max_depth is an error (the safetensors header needs 3 levels);
//   * the input must be UTF-8 (checked by the caller or by parse()), with no raw control bytes
//     inside strings; lone UTF-16 surrogates in \u escapes are rejected;
//   * numbers keep their lexeme, so a shape entry is read as an exact unsigned 64-bit integer
//     (as_u64 rejects "-1", "2.0", "1e3" and anything above 2^64 - 1) instead of via a double.
// Every error is a vlat::error naming the byte offset (relative to the parsed text plus the
// caller's base offset, so safetensors messages give absolute file offsets).
#pragma once

#include <charconv>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <forward_list>
#include <system_error>
#include <unordered_set>
#include <limits>
#include <sstream>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "vlat/core/assert.hpp"

namespace vlat::io::json {

enum class kind : std::uint8_t { null, boolean, number, string, array, object };

inline const char* kind_name(kind k) {
    switch (k) {
        case kind::null: return "null";
        case kind::boolean: return "boolean";
        case kind::number: return "number";
        case kind::string: return "string";
        case kind::array: return "array";
        case kind::object: return "object";
    }
    return "?";
}

// Reads a number lexeme that is a plain non-negative integer fitting 64 bits ("-1", "2.0", "1e3"
// and anything above 2^64 - 1 are not); false otherwise.
inline bool parse_u64(std::string_view lexeme, std::uint64_t& r) noexcept {
    if (lexeme.empty()) return false;
    r = 0;
    for (char c : lexeme) {
        if (c < '0' || c > '9') return false;
        if (__builtin_mul_overflow(r, std::uint64_t{10}, &r) || __builtin_add_overflow(r, std::uint64_t(c - '0'), &r)) return false;
    }
    return true;
}

// A JSON value. Objects keep insertion order (vector of members), so dump() is deterministic
// and the writer reproduces what it was given.
class value {
public:
    using member = std::pair<std::string, value>;

    value() = default;
    static value make_null() { return value(); }
    static value make_bool(bool b) { value v; v.kind_ = kind::boolean; v.bool_ = b; return v; }
    static value make_string(std::string s) { value v; v.kind_ = kind::string; v.text_ = std::move(s); return v; }
    static value make_array() { value v; v.kind_ = kind::array; return v; }
    static value make_object() { value v; v.kind_ = kind::object; return v; }
    // From a lexeme already validated by the grammar.
    static value make_number_lexeme(std::string lexeme) { value v; v.kind_ = kind::number; v.text_ = std::move(lexeme); return v; }
    static value make_number(std::uint64_t u) { return make_number_lexeme(std::to_string(u)); }
    static value make_number(std::int64_t i) { return make_number_lexeme(std::to_string(i)); }
    // Shortest text that reads back to the same double; locale-independent (std::to_chars).
    static value make_number(double d) {
        VLAT_CHECK(d == d && d - d == 0, "json: cannot represent a non-finite number (" << d << ")");
        char buf[32];
        const auto r = std::to_chars(buf, buf + sizeof buf, d);
        // to_chars may print "1e+20" or "5": both are valid JSON numbers.
        return make_number_lexeme(std::string(buf, r.ptr));
    }

    kind type() const noexcept { return kind_; }
    // Byte offset of the value's first character in the parsed text (plus parse_options::base_offset).
    std::size_t offset() const noexcept { return offset_; }
    bool is_null() const noexcept { return kind_ == kind::null; }
    bool is_bool() const noexcept { return kind_ == kind::boolean; }
    bool is_number() const noexcept { return kind_ == kind::number; }
    bool is_string() const noexcept { return kind_ == kind::string; }
    bool is_array() const noexcept { return kind_ == kind::array; }
    bool is_object() const noexcept { return kind_ == kind::object; }

    bool as_bool() const { expect(kind::boolean); return bool_; }
    const std::string& as_string() const { expect(kind::string); return text_; }
    const std::string& lexeme() const { expect(kind::number); return text_; }
    // Nearest double (locale-independent std::from_chars).
    double as_double() const {
        expect(kind::number);
        double d = 0;
        const auto r = std::from_chars(text_.data(), text_.data() + text_.size(), d);
        if (r.ec == std::errc::result_out_of_range) {
            // Overflow gives +-Inf; underflow (a negative exponent) gives +-0.
            const auto e = text_.find_first_of("eE");
            const bool tiny = e != std::string::npos && e + 1 < text_.size() && text_[e + 1] == '-';
            const double mag = tiny ? 0.0 : HUGE_VAL;
            return text_[0] == '-' ? -mag : mag;
        }
        return d;
    }
    // True when the lexeme is a plain non-negative integer that fits 64 bits.
    bool is_u64() const noexcept {
        std::uint64_t r = 0;
        return kind_ == kind::number && parse_u64(text_, r);
    }
    std::uint64_t as_u64() const {
        VLAT_CHECK(is_u64(), "json: expected a non-negative integer, got " << (is_number() ? text_ : kind_name(kind_)));
        std::uint64_t r = 0;
        for (char c : text_) r = r * 10 + std::uint64_t(c - '0');
        return r;
    }
    const std::vector<value>& as_array() const { expect(kind::array); return items_; }
    std::vector<value>& as_array() { expect(kind::array); return items_; }
    const std::vector<member>& as_object() const { expect(kind::object); return members_; }

    // Object access. find() returns nullptr when the key is absent.
    const value* find(std::string_view key) const {
        expect(kind::object);
        for (const auto& m : members_)
            if (m.first == key) return &m.second;
        return nullptr;
    }
    const value& at(std::string_view key) const {
        const value* v = find(key);
        VLAT_CHECK(v != nullptr, "json: missing key '" << key << "'");
        return *v;
    }
    // Sets or replaces a member (keeps keys unique).
    value& set(std::string key, value v) {
        expect(kind::object);
        for (auto& m : members_)
            if (m.first == key) return m.second = std::move(v);
        members_.emplace_back(std::move(key), std::move(v));
        return members_.back().second;
    }
    void push_back(value v) { expect(kind::array); items_.push_back(std::move(v)); }
    std::size_t size() const noexcept { return kind_ == kind::array ? items_.size() : kind_ == kind::object ? members_.size() : 0; }

    // Compact serialisation (no whitespace); strings escaped per RFC 8259, UTF-8 kept as is.
    std::string dump() const {
        std::string out;
        dump_to(out);
        return out;
    }
    void dump_to(std::string& out) const {
        switch (kind_) {
            case kind::null: out += "null"; break;
            case kind::boolean: out += bool_ ? "true" : "false"; break;
            case kind::number: out += text_; break;
            case kind::string: append_quoted(out, text_); break;
            case kind::array:
                out += '[';
                for (std::size_t i = 0; i < items_.size(); ++i) {
                    if (i) out += ',';
                    items_[i].dump_to(out);
                }
                out += ']';
                break;
            case kind::object:
                out += '{';
                for (std::size_t i = 0; i < members_.size(); ++i) {
                    if (i) out += ',';
                    append_quoted(out, members_[i].first);
                    out += ':';
                    members_[i].second.dump_to(out);
                }
                out += '}';
                break;
        }
    }

    static void append_quoted(std::string& out, std::string_view s) {
        static const char hex[] = "0123456789abcdef";
        out += '"';
        for (unsigned char c : s) {
            switch (c) {
                case '"': out += "\\\""; break;
                case '\\': out += "\\\\"; break;
                case '\n': out += "\\n"; break;
                case '\r': out += "\\r"; break;
                case '\t': out += "\\t"; break;
                case '\b': out += "\\b"; break;
                case '\f': out += "\\f"; break;
                default:
                    if (c < 0x20) {
                        out += "\\u00";
                        out += hex[c >> 4];
                        out += hex[c & 15];
                    } else {
                        out += char(c);
                    }
            }
        }
        out += '"';
    }

private:
    friend class dom_builder;
    void expect(kind k) const {
        VLAT_CHECK(kind_ == k, "json: expected " << kind_name(k) << ", got " << kind_name(kind_));
    }
    kind kind_ = kind::null;
    bool bool_ = false;
    std::size_t offset_ = 0;
    std::string text_;  // string contents or number lexeme
    std::vector<value> items_;
    std::vector<member> members_;
};

// Returns the offset of the first byte that is not part of a well-formed UTF-8 sequence
// (overlong forms, surrogates U+D800..DFFF and code points above U+10FFFF are ill-formed),
// or npos when all of s is valid.
inline std::size_t find_invalid_utf8(std::string_view s) noexcept {
    const auto* p = reinterpret_cast<const unsigned char*>(s.data());
    const std::size_t n = s.size();
    std::size_t i = 0;
    while (i < n) {
        const unsigned c = p[i];
        if (c < 0x80) { ++i; continue; }
        std::size_t len;
        unsigned lo = 0x80, hi = 0xBF;  // allowed range of the second byte
        if (c >= 0xC2 && c <= 0xDF) len = 2;
        else if (c == 0xE0) { len = 3; lo = 0xA0; }
        else if (c == 0xED) { len = 3; hi = 0x9F; }
        else if (c >= 0xE1 && c <= 0xEF) len = 3;
        else if (c == 0xF0) { len = 4; lo = 0x90; }
        else if (c >= 0xF1 && c <= 0xF3) len = 4;
        else if (c == 0xF4) { len = 4; hi = 0x8F; }
        else return i;
        if (i + len > n) return i;
        if (p[i + 1] < lo || p[i + 1] > hi) return i;
        for (std::size_t k = 2; k < len; ++k)
            if (p[i + k] < 0x80 || p[i + k] > 0xBF) return i;
        i += len;
    }
    return std::string_view::npos;
}

struct parse_options {
    std::size_t max_depth = 64;       // objects + arrays open at once
    std::size_t base_offset = 0;      // added to every offset in error messages
    const char* what = "JSON";        // names the document in error messages ("header", "config")
    bool allow_nul_escape = true;     // false: "\u0000" inside a string is an error
};

// The events of a streaming parse (parser::walk). Offsets are absolute (plus base_offset); a
// string_view argument is valid only during the call. The parser has checked everything JSON
// requires before each event: a handler sees only well-formed prefixes, and keys are unique in
// their object. A handler that wants to stop throws.
//   void begin_object(std::size_t at);   void end_object();
//   void begin_array(std::size_t at);    void end_array();
//   void key(std::string_view k, std::size_t at);                     // object members, in order
//   void scalar(kind k, std::string_view text, std::size_t at);       // string contents (escapes
//        resolved), number lexeme, "true" / "false", "null"
template <class H>
concept handler = requires(H& h, std::string_view s, std::size_t at, kind k) {
    h.begin_object(at);
    h.end_object();
    h.begin_array(at);
    h.end_array();
    h.key(s, at);
    h.scalar(k, s, at);
};

class parser {
public:
    parser(std::string_view text, const parse_options& opt) : s_(text), opt_(opt) {}

    // Checks the whole text and reports it to h as events. Memory: the open containers' key sets
    // (views into the text, copies only for keys with escapes); nothing is built.
    template <handler H>
    void walk(H& h) {
        if (const std::size_t bad = find_invalid_utf8(s_); bad != std::string_view::npos)
            fail(bad, "is not valid UTF-8");
        skip_ws();
        walk_value(h, 0);
        skip_ws();
        if (pos_ != s_.size()) fail(pos_, "has trailing characters after the top-level value");
    }
    value parse_document();

private:
    [[noreturn]] void fail(std::size_t at, const std::string& msg) const {
        std::ostringstream os;
        os << "invalid " << opt_.what << ": " << msg << " at byte " << (opt_.base_offset + at);
        throw vlat::error(os.str());
    }
    static bool is_ws(char c) noexcept { return c == ' ' || c == '\t' || c == '\n' || c == '\r'; }
    void skip_ws() noexcept {
        while (pos_ < s_.size() && is_ws(s_[pos_])) ++pos_;
    }
    char peek() const { return pos_ < s_.size() ? s_[pos_] : '\0'; }
    bool at_end() const noexcept { return pos_ >= s_.size(); }
    std::size_t abs(std::size_t at) const noexcept { return opt_.base_offset + at; }

    template <class H>
    void walk_value(H& h, std::size_t depth) {
        if (at_end()) fail(pos_, "unexpected end of input, expected a value");
        const std::size_t at = pos_;
        const char c = s_[pos_];
        switch (c) {
            case '{': walk_object(h, depth + 1); return;
            case '[': walk_array(h, depth + 1); return;
            case '"': {
                const std::string_view text = string_token(scratch_);
                h.scalar(kind::string, text, abs(at));
                return;
            }
            case 't': literal("true"); h.scalar(kind::boolean, "true", abs(at)); return;
            case 'f': literal("false"); h.scalar(kind::boolean, "false", abs(at)); return;
            case 'n': literal("null"); h.scalar(kind::null, "null", abs(at)); return;
            default:
                if (c == '-' || (c >= '0' && c <= '9')) {
                    const std::string_view lexeme = number_token();
                    h.scalar(kind::number, lexeme, abs(at));
                    return;
                }
                fail(pos_, std::string("unexpected character ") + describe(c));
        }
    }
    static std::string describe(char c) {
        const auto u = static_cast<unsigned char>(c);
        char buf[16];
        if (u >= 0x20 && u < 0x7f) std::snprintf(buf, sizeof buf, "'%c'", c);
        else std::snprintf(buf, sizeof buf, "0x%02x", u);
        return buf;
    }
    void literal(const char* word) {
        const std::size_t n = std::strlen(word);
        if (s_.substr(pos_, n) != word) fail(pos_, std::string("invalid literal, expected '") + word + "'");
        pos_ += n;
    }
    void check_depth(std::size_t depth) const {
        if (depth > opt_.max_depth) fail(pos_, "nesting too deep (limit " + std::to_string(opt_.max_depth) + ")");
    }
    template <class H>
    void walk_object(H& h, std::size_t depth) {
        check_depth(depth);
        h.begin_object(abs(pos_));
        ++pos_;  // '{'
        // A hash set keeps duplicate detection linear: a 100 MB header can hold millions of keys.
        // Keys without escapes are views into the text; the others are copied into `escaped`.
        std::unordered_set<std::string_view> seen;
        std::forward_list<std::string> escaped;
        skip_ws();
        if (peek() == '}') { ++pos_; h.end_object(); return; }
        for (;;) {
            skip_ws();
            if (peek() != '"') fail(pos_, "expected a string key");
            const std::size_t key_at = pos_;
            std::string_view key = string_token(scratch_);
            if (key.data() == scratch_.data()) key = escaped.emplace_front(key);
            if (!seen.insert(key).second) fail(key_at, "duplicate key '" + std::string(key) + "'");
            skip_ws();
            if (peek() != ':') fail(pos_, "expected ':' after key '" + std::string(key) + "'");
            ++pos_;
            h.key(key, abs(key_at));
            skip_ws();
            walk_value(h, depth);
            skip_ws();
            if (peek() == ',') { ++pos_; continue; }
            if (peek() == '}') { ++pos_; h.end_object(); return; }
            fail(pos_, "expected ',' or '}' in object");
        }
    }
    template <class H>
    void walk_array(H& h, std::size_t depth) {
        check_depth(depth);
        h.begin_array(abs(pos_));
        ++pos_;  // '['
        skip_ws();
        if (peek() == ']') { ++pos_; h.end_array(); return; }
        for (;;) {
            skip_ws();
            walk_value(h, depth);
            skip_ws();
            if (peek() == ',') { ++pos_; continue; }
            if (peek() == ']') { ++pos_; h.end_array(); return; }
            fail(pos_, "expected ',' or ']' in array");
        }
    }
    // number = [-] (0 | [1-9][0-9]*) [. [0-9]+] [(e|E) [+-] [0-9]+]
    std::string_view number_token() {
        const std::size_t start = pos_;
        auto digits = [&] {
            const std::size_t d0 = pos_;
            while (pos_ < s_.size() && s_[pos_] >= '0' && s_[pos_] <= '9') ++pos_;
            return pos_ - d0;
        };
        if (peek() == '-') ++pos_;
        if (peek() == '0') {
            ++pos_;
            if (peek() >= '0' && peek() <= '9') fail(start, "number with a leading zero");
        } else if (digits() == 0) {
            fail(start, "invalid number");
        }
        if (peek() == '.') {
            ++pos_;
            if (digits() == 0) fail(pos_, "expected digits after '.' in number");
        }
        if (peek() == 'e' || peek() == 'E') {
            ++pos_;
            if (peek() == '+' || peek() == '-') ++pos_;
            if (digits() == 0) fail(pos_, "expected digits in exponent");
        }
        return s_.substr(start, pos_ - start);
    }
    unsigned hex4() {
        if (pos_ + 4 > s_.size()) fail(pos_, "truncated \\u escape");
        unsigned v = 0;
        for (int k = 0; k < 4; ++k) {
            const char c = s_[pos_ + k];
            unsigned d;
            if (c >= '0' && c <= '9') d = unsigned(c - '0');
            else if (c >= 'a' && c <= 'f') d = unsigned(c - 'a' + 10);
            else if (c >= 'A' && c <= 'F') d = unsigned(c - 'A' + 10);
            else fail(pos_ + k, "invalid hex digit in \\u escape");
            v = v * 16 + d;
        }
        pos_ += 4;
        return v;
    }
    static void append_utf8(std::string& out, unsigned cp) {
        if (cp < 0x80) {
            out += char(cp);
        } else if (cp < 0x800) {
            out += char(0xC0 | (cp >> 6));
            out += char(0x80 | (cp & 0x3F));
        } else if (cp < 0x10000) {
            out += char(0xE0 | (cp >> 12));
            out += char(0x80 | ((cp >> 6) & 0x3F));
            out += char(0x80 | (cp & 0x3F));
        } else {
            out += char(0xF0 | (cp >> 18));
            out += char(0x80 | ((cp >> 12) & 0x3F));
            out += char(0x80 | ((cp >> 6) & 0x3F));
            out += char(0x80 | (cp & 0x3F));
        }
    }
    // The contents of the string at pos_: a view into the text when it has no escapes, else into
    // `out` (escapes resolved).
    std::string_view string_token(std::string& out) {
        const std::size_t start = pos_;
        ++pos_;  // '"'
        std::size_t run = pos_;  // start of the current unescaped run
        while (pos_ < s_.size()) {
            const char c = s_[pos_];
            if (c == '"' || c == '\\' || static_cast<unsigned char>(c) < 0x20) break;
            ++pos_;
        }
        if (pos_ < s_.size() && s_[pos_] == '"') {
            ++pos_;
            return s_.substr(run, pos_ - 1 - run);
        }
        out.clear();
        for (;;) {
            if (at_end()) fail(start, "unterminated string");
            const char c = s_[pos_];
            if (c == '"') {
                out.append(s_.substr(run, pos_ - run));
                ++pos_;
                return out;
            }
            if (static_cast<unsigned char>(c) < 0x20) fail(pos_, "raw control character " + describe(c) + " in string");
            if (c != '\\') { ++pos_; continue; }
            out.append(s_.substr(run, pos_ - run));
            const std::size_t esc_at = pos_;
            ++pos_;
            if (at_end()) fail(esc_at, "unterminated escape");
            const char e = s_[pos_++];
            switch (e) {
                case '"': out += '"'; break;
                case '\\': out += '\\'; break;
                case '/': out += '/'; break;
                case 'b': out += '\b'; break;
                case 'f': out += '\f'; break;
                case 'n': out += '\n'; break;
                case 'r': out += '\r'; break;
                case 't': out += '\t'; break;
                case 'u': {
                    unsigned cp = hex4();
                    if (cp >= 0xDC00 && cp <= 0xDFFF) fail(esc_at, "lone low surrogate in \\u escape");
                    if (cp >= 0xD800 && cp <= 0xDBFF) {
                        if (s_.substr(pos_, 2) != "\\u") fail(esc_at, "high surrogate not followed by a low surrogate");
                        pos_ += 2;
                        const unsigned lo = hex4();
                        if (lo < 0xDC00 || lo > 0xDFFF) fail(esc_at, "high surrogate not followed by a low surrogate");
                        cp = 0x10000 + ((cp - 0xD800) << 10) + (lo - 0xDC00);
                    }
                    if (cp == 0 && !opt_.allow_nul_escape) fail(esc_at, "\\u0000 (NUL) in string");
                    append_utf8(out, cp);
                    break;
                }
                default: fail(esc_at, std::string("invalid escape \\") + describe(e));
            }
            run = pos_;
        }
    }

    std::string_view s_;
    parse_options opt_;
    std::size_t pos_ = 0;
    std::string scratch_;  // contents of the last string that had escapes
};

// Builds the value tree from a walk.
class dom_builder {
public:
    value root;

    void begin_object(std::size_t at) { stack_.push_back(&place(value::make_object(), at)); }
    void begin_array(std::size_t at) { stack_.push_back(&place(value::make_array(), at)); }
    void end_object() { stack_.pop_back(); }
    void end_array() { stack_.pop_back(); }
    void key(std::string_view k, std::size_t) { key_.assign(k); }
    void scalar(kind k, std::string_view text, std::size_t at) {
        switch (k) {
            case kind::string: place(value::make_string(std::string(text)), at); return;
            case kind::number: place(value::make_number_lexeme(std::string(text)), at); return;
            case kind::boolean: place(value::make_bool(text == "true"), at); return;
            default: place(value::make_null(), at); return;
        }
    }

private:
    // The new value's slot: the root, the next array item or the member named by the last key.
    // Pointers on the stack stay valid: only the innermost open container grows.
    value& place(value v, std::size_t at) {
        v.offset_ = at;
        if (stack_.empty()) return root = std::move(v);
        value& top = *stack_.back();
        if (top.kind_ == kind::array) return top.items_.emplace_back(std::move(v));
        return top.members_.emplace_back(std::move(key_), std::move(v)).second;
    }
    std::vector<value*> stack_;
    std::string key_;
};

inline value parser::parse_document() {
    dom_builder b;
    walk(b);
    return std::move(b.root);
}

inline value parse(std::string_view text, const parse_options& opt = {}) { return parser(text, opt).parse_document(); }

}  // namespace vlat::io::json
