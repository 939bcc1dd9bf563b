#include "ct4d/core/xml_lite.hpp"

#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdlib>

#include "ct4d/core/errors.hpp"

namespace ct4d::xml_lite {

namespace {

std::string trim(const std::string& s) {
  std::size_t b = 0, e = s.size();
  while (b < e && std::isspace(static_cast<unsigned char>(s[b]))) ++b;
  while (e > b && std::isspace(static_cast<unsigned char>(s[e - 1]))) --e;
  return s.substr(b, e - b);
}

class Parser {
 public:
  Parser(const std::string& x, const std::string& src) : x_(x), src_(src) {}

  Node document() {
    Node root;
    root.name = "#document";
    while (true) {
      skip_misc();
      if (pos_ >= x_.size()) break;
      if (x_[pos_] != '<') fail("text outside the root element");
      root.children.push_back(element(0));
    }
    if (root.children.empty()) fail("no element");
    return root;
  }

 private:
  [[noreturn]] void fail(const std::string& why) {
    throw InputError(src_, "xml at byte " + std::to_string(pos_), x_.substr(pos_, 20), why);
  }
  bool starts(const char* s) const { return x_.compare(pos_, std::char_traits<char>::length(s), s) == 0; }
  void skip_ws() {
    while (pos_ < x_.size() && std::isspace(static_cast<unsigned char>(x_[pos_]))) ++pos_;
  }
  void skip_until(const char* end) {
    const std::size_t p = x_.find(end, pos_);
    if (p == std::string::npos) fail(std::string("unterminated construct, expected ") + end);
    pos_ = p + std::char_traits<char>::length(end);
  }
  void skip_misc() {
    while (true) {
      skip_ws();
      if (starts("<?")) skip_until("?>");
      else if (starts("<!--")) skip_until("-->");
      else if (starts("<!")) skip_until(">");
      else break;
    }
  }
  std::string name() {
    const std::size_t b = pos_;
    while (pos_ < x_.size() && (std::isalnum(static_cast<unsigned char>(x_[pos_])) || x_[pos_] == '_' ||
                                x_[pos_] == '-' || x_[pos_] == '.' || x_[pos_] == ':'))
      ++pos_;
    if (b == pos_) fail("expected a name");
    return x_.substr(b, pos_ - b);
  }
  std::string unescape(const std::string& s) {
    std::string o;
    for (std::size_t i = 0; i < s.size(); ++i) {
      if (s[i] != '&') {
        o += s[i];
        continue;
      }
      const std::size_t e = s.find(';', i);
      if (e == std::string::npos) fail("bad entity");
      const std::string ent = s.substr(i + 1, e - i - 1);
      if (ent == "lt") o += '<';
      else if (ent == "gt") o += '>';
      else if (ent == "amp") o += '&';
      else if (ent == "quot") o += '"';
      else if (ent == "apos") o += '\'';
      else if (!ent.empty() && ent[0] == '#') {
        const long c = ent.size() > 1 && ent[1] == 'x' ? std::strtol(ent.c_str() + 2, nullptr, 16)
                                                       : std::strtol(ent.c_str() + 1, nullptr, 10);
        if (c > 0 && c < 128) o += static_cast<char>(c);
        else o += '?';
      } else fail("unknown entity &" + ent + ";");
      i = e;
    }
    return o;
  }
  Node element(int depth) {
    if (depth > 64) fail("elements nested deeper than 64");
    Node n;
    ++pos_;  // '<'
    n.name = name();
    while (true) {
      skip_ws();
      if (pos_ >= x_.size()) fail("unterminated start tag");
      if (starts("/>")) {
        pos_ += 2;
        return n;
      }
      if (x_[pos_] == '>') {
        ++pos_;
        break;
      }
      std::string k = name();
      skip_ws();
      if (pos_ >= x_.size() || x_[pos_] != '=') fail("expected '=' after attribute " + k);
      ++pos_;
      skip_ws();
      if (pos_ >= x_.size() || (x_[pos_] != '"' && x_[pos_] != '\'')) fail("expected a quoted value");
      const char q = x_[pos_++];
      const std::size_t e = x_.find(q, pos_);
      if (e == std::string::npos) fail("unterminated attribute value");
      n.attributes.emplace_back(k, unescape(x_.substr(pos_, e - pos_)));
      pos_ = e + 1;
    }
    std::string text;
    while (true) {
      if (pos_ >= x_.size()) fail("missing end tag </" + n.name + ">");
      if (starts("</")) {
        pos_ += 2;
        const std::string end = name();
        if (end != n.name) fail("end tag </" + end + "> does not match <" + n.name + ">");
        skip_ws();
        if (pos_ >= x_.size() || x_[pos_] != '>') fail("bad end tag");
        ++pos_;
        n.text = trim(unescape(text));
        return n;
      }
      if (starts("<!--")) {
        skip_until("-->");
      } else if (starts("<![CDATA[")) {
        pos_ += 9;
        const std::size_t e = x_.find("]]>", pos_);
        if (e == std::string::npos) fail("unterminated CDATA");
        text += x_.substr(pos_, e - pos_);
        pos_ = e + 3;
      } else if (starts("<?")) {
        skip_until("?>");
      } else if (x_[pos_] == '<') {
        n.children.push_back(element(depth + 1));
      } else {
        const std::size_t e = x_.find('<', pos_);
        const std::size_t stop = e == std::string::npos ? x_.size() : e;
        text += x_.substr(pos_, stop - pos_);
        pos_ = stop;
      }
    }
  }

  const std::string& x_;
  const std::string& src_;
  std::size_t pos_ = 0;
};

}  // namespace

const Node* Node::find(const std::string& c) const {
  for (const auto& ch : children)
    if (ch.name == c) return &ch;
  return nullptr;
}

const Node* Node::find_deep(const std::string& c) const {
  for (const auto& ch : children) {
    if (ch.name == c) return &ch;
    if (const Node* d = ch.find_deep(c)) return d;
  }
  return nullptr;
}

const std::string* Node::attribute(const std::string& k) const {
  for (const auto& a : attributes)
    if (a.first == k) return &a.second;
  return nullptr;
}

Node parse(const std::string& xml, const std::string& source) { return Parser(xml, source).document(); }

double to_double(const std::string& text, const std::string& source, const std::string& field) {
  const std::string t = trim(text);
  if (t.empty()) throw InputError(source, field, "\"\"", "expected a number");
  errno = 0;
  char* end = nullptr;
  const double v = std::strtod(t.c_str(), &end);
  if (end != t.c_str() + t.size() || errno == ERANGE || !std::isfinite(v))
    throw InputError(source, field, "\"" + t + "\"", "expected a finite number");
  return v;
}

}  // namespace ct4d::xml_lite
