// The typed YAML configuration (yaml-cpp).
#include "core/config.h"

#include <fmt/format.h>
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>

namespace sat2dsm::core {

namespace {

const YAML::Node& AsNode(const void* p) { return *static_cast<const YAML::Node*>(p); }

std::string NumberText(double v) {
  if (std::isfinite(v) && v == std::round(v) && std::abs(v) < 1e15)
    return fmt::format("{}", static_cast<int64_t>(v));
  return fmt::format("{}", v);
}

std::string Quoted(const std::string& s) {
  YAML::Emitter e;
  e << YAML::DoubleQuoted << s;
  return e.c_str();
}

// A scalar of the expected type, or an error text.
template <typename T>
std::string ScalarAs(const YAML::Node& n, const std::string& type, T& out) {
  if (!n.IsScalar()) return "expected " + type;
  try {
    out = n.as<T>();
  } catch (const YAML::Exception&) {
    return "expected " + type + ", got '" + n.Scalar() + "'";
  }
  return "";
}

}  // namespace

void ConfigSchema::Declare(const std::string& key, Key k) {
  if (keys_.count(key)) throw Error("internal: config key '" + key + "' declared twice");
  k.default_text = k.print();
  keys_[key] = std::move(k);
  order_.push_back(key);
}

void ConfigSchema::Add(const std::string& key, double* f, const std::string& help,
                       std::function<std::string(double)> check) {
  Declare(key, {"number", help, "",
                [f, check](const void* p) {
                  double v = 0;
                  std::string e = ScalarAs(AsNode(p), "a number", v);
                  if (e.empty() && !std::isfinite(v)) e = "expected a finite number";
                  if (e.empty() && check) e = check(v);
                  if (e.empty()) *f = v;
                  return e;
                },
                [f] { return NumberText(*f); }});
}

void ConfigSchema::Add(const std::string& key, int* f, const std::string& help,
                       std::function<std::string(int)> check) {
  Declare(key, {"integer", help, "",
                [f, check](const void* p) {
                  int v = 0;
                  std::string e = ScalarAs(AsNode(p), "an integer", v);
                  if (e.empty() && check) e = check(v);
                  if (e.empty()) *f = v;
                  return e;
                },
                [f] { return std::to_string(*f); }});
}

void ConfigSchema::Add(const std::string& key, bool* f, const std::string& help) {
  Declare(key, {"boolean", help, "",
                [f](const void* p) {
                  bool v = false;
                  std::string e = ScalarAs(AsNode(p), "true or false", v);
                  if (e.empty()) *f = v;
                  return e;
                },
                [f] { return std::string(*f ? "true" : "false"); }});
}

void ConfigSchema::Add(const std::string& key, std::string* f, const std::string& help,
                       std::vector<std::string> choices) {
  std::string type = "string";
  if (!choices.empty()) {
    type = "one of";
    for (const std::string& c : choices) type += " " + c;
  }
  Declare(key, {type, help, "",
                [f, choices](const void* p) {
                  std::string v;
                  std::string e = ScalarAs(AsNode(p), "a string", v);
                  if (e.empty() && !choices.empty() &&
                      std::find(choices.begin(), choices.end(), v) == choices.end()) {
                    e = "'" + v + "' is not one of";
                    for (const std::string& c : choices) e += " " + c;
                  }
                  if (e.empty()) *f = v;
                  return e;
                },
                [f] { return Quoted(*f); }});
}

void ConfigSchema::Add(const std::string& key, std::vector<double>* f, const std::string& help,
                       size_t size) {
  const std::string type =
      size ? fmt::format("list of {} numbers (empty: unset)", size) : "list of numbers";
  Declare(key, {type, help, "",
                [f, size](const void* p) {
                  const YAML::Node& n = AsNode(p);
                  if (!n.IsSequence()) return std::string("expected a list like [1, 2]");
                  std::vector<double> v;
                  for (const YAML::Node& x : n) {
                    double d = 0;
                    std::string e = ScalarAs(x, "a number in the list", d);
                    if (e.empty() && !std::isfinite(d))
                      e = "expected finite numbers in the list, got '" + x.Scalar() + "'";
                    if (!e.empty()) return e;
                    v.push_back(d);
                  }
                  if (size && !v.empty() && v.size() != size)
                    return fmt::format("expected {} numbers, got {}", size, v.size());
                  *f = v;
                  return std::string();
                },
                [f] {
                  std::string s = "[";
                  for (size_t i = 0; i < f->size(); ++i) s += (i ? ", " : "") + NumberText((*f)[i]);
                  return s + "]";
                }});
}

void ConfigSchema::Add(const std::string& key, std::vector<std::string>* f,
                       const std::string& help) {
  Declare(key, {"list of strings", help, "",
                [f](const void* p) {
                  const YAML::Node& n = AsNode(p);
                  if (!n.IsSequence()) return std::string("expected a list like [a.tif, b.tif]");
                  std::vector<std::string> v;
                  for (const YAML::Node& x : n) {
                    std::string s;
                    std::string e = ScalarAs(x, "a string in the list", s);
                    if (!e.empty()) return e;
                    v.push_back(s);
                  }
                  *f = v;
                  return std::string();
                },
                [f] {
                  std::string s = "[";
                  for (size_t i = 0; i < f->size(); ++i) s += (i ? ", " : "") + Quoted((*f)[i]);
                  return s + "]";
                }});
}

Status ConfigSchema::LoadYamlFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) return Status::Failure(path + ": cannot read the config file (check the path)");
  std::stringstream ss;
  ss << in.rdbuf();
  return LoadYamlText(ss.str(), path);
}

Status ConfigSchema::LoadYamlText(const std::string& text, const std::string& origin) {
  YAML::Node root;
  try {
    root = YAML::Load(text);
  } catch (const YAML::Exception& e) {
    return Status::Failure(fmt::format("{}: not valid YAML: {}", origin, e.what()));
  }
  if (root.IsNull()) return Status::Ok();
  if (!root.IsMap()) return Status::Failure(origin + ": expected a mapping of keys to values");
  // Walks nested maps; a map under a key that is itself declared is a value (none is today).
  std::function<Status(const YAML::Node&, const std::string&)> walk =
      [&](const YAML::Node& map, const std::string& prefix) -> Status {
    for (const auto& kv : map) {
      // A list or mapping as a key (`[a]: 1`, `? {a: 1}`) has no name: as<std::string> would
      // throw yaml-cpp's "bad conversion", which names neither the file nor the key.
      if (kv.first.IsSequence() || kv.first.IsMap())
        return Status::Failure(fmt::format(
            "{}: line {}: a key{} is a list or mapping; keys are names like fusion.gamma", origin,
            kv.first.Mark().line + 1,
            prefix.empty() ? "" : " under '" + prefix.substr(0, prefix.size() - 1) + "'"));
      const std::string key = prefix + kv.first.as<std::string>();
      auto it = keys_.find(key);
      if (it == keys_.end()) {
        if (kv.second.IsMap()) {
          if (Status s = walk(kv.second, key + "."); !s.ok()) return s;
          continue;
        }
        return Status::Failure(fmt::format(
            "{}: unknown key '{}' (see `sat2dsm run --help-config` for the keys)", origin, key));
      }
      const std::string e = it->second.parse(&kv.second);
      if (!e.empty()) return Status::Failure(fmt::format("{}: key '{}': {}", origin, key, e));
      given_.push_back(key);
    }
    return Status::Ok();
  };
  return walk(root, "");
}

Status ConfigSchema::Set(const std::string& assignment) {
  const size_t eq = assignment.find('=');
  if (eq == std::string::npos || eq == 0)
    return Status::Failure("--set '" + assignment + "': expected key=value");
  const std::string key = assignment.substr(0, eq);
  auto it = keys_.find(key);
  if (it == keys_.end())
    return Status::Failure(
        fmt::format("--set: unknown key '{}' (see `sat2dsm run --help-config` for the keys)", key));
  YAML::Node value;
  try {
    value = YAML::Load(assignment.substr(eq + 1));
  } catch (const YAML::Exception& e) {
    return Status::Failure(fmt::format("--set {}: not a valid value: {}", key, e.what()));
  }
  const std::string e = it->second.parse(&value);
  if (!e.empty()) return Status::Failure(fmt::format("--set {}: {}", key, e));
  given_.push_back(key);
  return Status::Ok();
}

std::string ConfigSchema::ToYaml() const {
  // Keys are grouped by their first component, in declaration order.
  std::string out, group;
  for (const std::string& key : order_) {
    const Key& k = keys_.at(key);
    const size_t dot = key.find('.');
    const std::string g = dot == std::string::npos ? "" : key.substr(0, dot);
    if (g != group) {
      if (!g.empty()) out += g + ":\n";
      group = g;
    }
    const std::string indent = g.empty() ? "" : "  ";
    const std::string name = g.empty() ? key : key.substr(dot + 1);
    out += indent + "# " + k.help + "\n" + indent + name + ": " + k.print() + "\n";
  }
  return out;
}

std::string ConfigSchema::MarkdownTable() const {
  std::string out = "| key | type | default | what |\n|---|---|---|---|\n";
  for (const std::string& key : order_) {
    const Key& k = keys_.at(key);
    out += fmt::format("| `{}` | {} | `{}` | {} |\n", key, k.type, k.default_text, k.help);
  }
  return out;
}

}  // namespace sat2dsm::core
