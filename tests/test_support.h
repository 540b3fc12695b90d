// Shared helpers for the test suite: where the third-party data lives, temp folders, running the
// CLI. Data comes from ../shared/data (override with SAT2DSM_TEST_DATA); tests skip when absent.
#pragma once

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>
#include <string>
#include <vector>

namespace sat2dsm::testing {

inline std::string TestDataDir() {
  if (const char* env = std::getenv("SAT2DSM_TEST_DATA")) return env;
  return SAT2DSM_TEST_DATA_DEFAULT;
}

// Absolute path of a file under the test data folder.
inline std::string DataPath(const std::string& rel) { return TestDataDir() + "/" + rel; }

inline std::string SourcePath(const std::string& rel) {
  return std::string(SAT2DSM_SOURCE_DIR) + "/" + rel;
}

// The bytes of a file ("" if it cannot be read).
inline std::string ReadFileBytes(const std::filesystem::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// The regular files under a folder of the source tree, recursively, sorted (none if it is absent):
// e.g. a fuzz target's seed corpus.
inline std::vector<std::filesystem::path> SourceFilesUnder(const std::string& rel) {
  std::vector<std::filesystem::path> out;
  const std::filesystem::path dir = SourcePath(rel);
  if (std::filesystem::is_directory(dir))
    for (const auto& e : std::filesystem::recursive_directory_iterator(dir))
      if (e.is_regular_file()) out.push_back(e.path());
  std::sort(out.begin(), out.end());
  return out;
}

// A fresh empty folder under the system temp dir, removed at destruction.
class TempDir {
 public:
  TempDir() {
    std::random_device rd;
    path_ = std::filesystem::temp_directory_path() /
            ("sat2dsm_test_" + std::to_string(rd()) + std::to_string(rd()));
    std::filesystem::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  std::string path() const { return path_.string(); }
  std::string operator/(const std::string& name) const { return (path_ / name).string(); }

 private:
  std::filesystem::path path_;
};

struct CommandResult {
  int exit_code = -1;
  std::string out;  // stdout and stderr, merged
};

// True when a run's output holds a report of ASan, LeakSanitizer, UBSan or TSan (the asan and tsan
// presets' builds). Checked on every CLI run: ASan, LeakSanitizer and UBSan exit with code 1, like
// a clean refusal, so a bad-input test's exit-code check alone would pass over them.
inline bool HasSanitizerReport(const std::string& out) {
  for (const char* mark : {"ERROR: AddressSanitizer", "ERROR: LeakSanitizer",
                           "WARNING: ThreadSanitizer", "ThreadSanitizer: ", ": runtime error: "})
    if (out.find(mark) != std::string::npos) return true;
  return false;
}

// Runs the sat2dsm binary with `args` (a shell-quoted string), optional stdin text. With
// `file_limit_kib` > 0 it runs under `ulimit -f` (a full disk: writes past that size fail) through
// bash -c '...', so `args` must then hold no single quote.
inline CommandResult RunCli(const std::string& args, const std::string& stdin_text = "",
                            int file_limit_kib = 0) {
  TempDir tmp;
  const std::string in = tmp / "stdin.txt";
  {
    FILE* f = std::fopen(in.c_str(), "w");
    std::fputs(stdin_text.c_str(), f);
    std::fclose(f);
  }
  std::string cmd = std::string(SAT2DSM_BINARY) + " " + args;
  if (file_limit_kib > 0)
    cmd = "bash -c 'ulimit -f " + std::to_string(file_limit_kib) + "; exec " + cmd + "'";
  cmd += " < " + in + " 2>&1";
  CommandResult r;
  FILE* p = popen(cmd.c_str(), "r");
  std::array<char, 4096> buf;
  size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), p)) > 0) r.out.append(buf.data(), n);
  const int status = pclose(p);
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  EXPECT_FALSE(HasSanitizerReport(r.out)) << "sanitizer report from: sat2dsm " << args << "\n"
                                          << r.out;
  return r;
}

// The one check of a CLI run that must fail on bad input: exit code 1 and an error line starting
// "error: " + `message` (the what, which file or option, and what to do).
inline void ExpectCliError(const CommandResult& r, const std::string& message) {
  EXPECT_EQ(r.exit_code, 1) << r.out;
  EXPECT_NE(r.out.find("error: " + message), std::string::npos)
      << "expected the line: error: " << message << "\ngot: " << r.out;
}
// Runs `sat2dsm ARGS` and checks it as above; returns the run for further checks.
inline CommandResult ExpectCliError(const std::string& args, const std::string& message) {
  CommandResult r = RunCli(args);
  EXPECT_NE(r.exit_code, 0) << args;
  ExpectCliError(r, message);
  return r;
}

// After a failed run: nothing at `out` that looks finished, neither the product nor its
// <stem>.report.json, and no temporary file (.partial*, .tmp.*) left in its folder but the resume
// journal <out>.partial.tiles (tiling/tile_journal.h).
inline void ExpectNoOutput(const std::string& out) {
  namespace fs = std::filesystem;
  const fs::path p(out);
  EXPECT_FALSE(fs::exists(p)) << out;
  EXPECT_FALSE(fs::exists(fs::path(p).replace_extension(".report.json"))) << out;
  std::error_code ec;
  if (!fs::is_directory(p.parent_path(), ec)) return;
  for (const auto& e : fs::directory_iterator(p.parent_path(), ec)) {
    const std::string name = e.path().filename().string();
    // The resume journal of a run that failed after finishing tiles is kept on purpose.
    if (name == p.filename().string() + ".partial.tiles") continue;
    EXPECT_EQ(name.find(".partial"), std::string::npos) << "left behind: " << e.path();
    EXPECT_EQ(name.find(".tmp."), std::string::npos) << "left behind: " << e.path();
  }
}

}  // namespace sat2dsm::testing

#define SAT2DSM_REQUIRE_FILE(path)                                          \
  do {                                                                      \
    if (!std::filesystem::exists(path))                                     \
      GTEST_SKIP() << "test data not found: " << (path)                     \
                   << " (set SAT2DSM_TEST_DATA to the shared/data folder)"; \
  } while (0)
