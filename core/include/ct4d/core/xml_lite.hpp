#pragma once
/// @file xml_lite.hpp
/// A small, strict XML reader for the configuration-like files of this field (RTK
/// geometry, OBI ProjectionInfo/acqui XML, TrueBeam Scan.xml): elements, attributes
/// and text; no DTD, namespaces or entities beyond the five predefined ones.

#include <string>
#include <vector>

namespace ct4d::xml_lite {

struct Node {
  std::string name;
  std::vector<std::pair<std::string, std::string>> attributes;
  std::string text;  ///< concatenated character data, trimmed
  std::vector<Node> children;
  /// First direct child with that name, or nullptr.
  const Node* find(const std::string& child) const;
  /// First descendant (depth first) with that name, or nullptr.
  const Node* find_deep(const std::string& descendant) const;
  const std::string* attribute(const std::string& key) const;
};

/// Parses a document; the returned node is a synthetic root whose children are the
/// document's top element(s). Throws InputError naming `source` and the byte offset.
Node parse(const std::string& xml, const std::string& source);

/// Parses a number, throwing InputError(source, field, text) when it is not one.
double to_double(const std::string& text, const std::string& source, const std::string& field);

}  // namespace ct4d::xml_lite
