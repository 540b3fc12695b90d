// Typed configuration keys declared once (name, help, unit, default = the bound field's value),
// read from YAML files (nested maps are dotted keys: `fusion: {method: adaptive}` is
// `fusion.method`) and from `--set key=value` overrides, and written back as the effective config.
// Unknown keys, wrong types and values refused by a key's check are errors naming the key and the
// file or option.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <variant>
#include <vector>

#include "core/status.h"

namespace sat2dsm::core {

class ConfigSchema {
 public:
  // Each Add binds a key to a field whose current value is the default. `check` (optional) returns
  // an error message ("" = accepted) for a parsed value, e.g. a range check.
  void Add(const std::string& key, double* field, const std::string& help,
           std::function<std::string(double)> check = {});
  void Add(const std::string& key, int* field, const std::string& help,
           std::function<std::string(int)> check = {});
  void Add(const std::string& key, bool* field, const std::string& help);
  // `choices` non-empty: the value must be one of them.
  void Add(const std::string& key, std::string* field, const std::string& help,
           std::vector<std::string> choices = {});
  // A list of numbers of exactly `size` entries (0 = any length; an empty list means unset).
  void Add(const std::string& key, std::vector<double>* field, const std::string& help,
           size_t size = 0);
  void Add(const std::string& key, std::vector<std::string>* field, const std::string& help);

  // Reads `path` (a YAML mapping); every key must be declared. Fails naming the file and key.
  Status LoadYamlFile(const std::string& path);
  // Parses YAML text (`origin` names it in messages).
  Status LoadYamlText(const std::string& text, const std::string& origin);
  // `key=value` with the value in YAML syntax (`--set fusion.gamma=0.6`, `--set aoi=[0,0,1,1]`).
  Status Set(const std::string& assignment);
  // The effective config: every key with its current value, nested by the dots, with the help
  // text as comments.
  std::string ToYaml() const;
  // A Markdown table of the keys (key, type, default, help) for the README.
  std::string MarkdownTable() const;
  bool Has(const std::string& key) const { return keys_.count(key) != 0; }
  // Keys given by a file or --set (not left at their defaults).
  const std::vector<std::string>& given() const { return given_; }

 private:
  struct Key {
    std::string type;  // "number", "integer", "boolean", "string", "list of numbers", ...
    std::string help;
    std::string default_text;
    std::function<std::string(const void* node)> parse;  // from a YAML::Node; "" = ok
    std::function<std::string()> print;                  // current value as YAML flow text
  };
  void Declare(const std::string& key, Key k);
  std::map<std::string, Key> keys_;
  std::vector<std::string> order_;
  std::vector<std::string> given_;
};

}  // namespace sat2dsm::core
