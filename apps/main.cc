// sat2dsm: one binary, one subcommand per job. Exit codes: 0 success, 1 error, 2 usage.
#include <malloc.h>

#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <string>

#include "apps/commands.h"
#include "core/log.h"
#include "core/status.h"

namespace sat2dsm::apps {

int RunGuarded(const std::function<int()>& body) {
  try {
    return body();
  } catch (const core::Error& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 1;
  }
}

}  // namespace sat2dsm::apps

namespace {

// glibc returns every freed block above its mmap threshold (128 KiB at start) to the system and
// trims an arena's top above 128 KiB, so OpenCV's per-window SIFT pyramids and the stages'
// scratch rasters, allocated and freed thousands of times, are page-faulted in anew each time:
// on the orientation's tie points that was a third of the CPU time (4.1 -> 2.6 s wall for one
// pair, bench/RESULTS.md). Blocks below 32 MiB now stay in the heap and up to 64 MiB of free top
// is kept; the tiling engine still gives freed pages back after every tile (malloc_trim), so the
// resident set stays flat. A user's own GLIBC_TUNABLES for malloc wins.
void TuneAllocator() {
  const char* tunables = std::getenv("GLIBC_TUNABLES");
  if (tunables && std::strstr(tunables, "glibc.malloc.")) return;
  mallopt(M_MMAP_THRESHOLD, 32 << 20);
  mallopt(M_TRIM_THRESHOLD, 64 << 20);
}

}  // namespace

int main(int argc, char** argv) {
  using namespace sat2dsm;
  TuneAllocator();
  // A file size limit (ulimit -f) must fail the write with EFBIG and run the error path (clear
  // message, partial files removed), not kill the process silently with SIGXFSZ.
  std::signal(SIGXFSZ, SIG_IGN);
  CLI::App app{"sat2dsm: digital surface models from multi-view satellite images (RPC cameras)"};
  app.require_subcommand(1);
  app.set_version_flag("--version", "sat2dsm 0.1.0");
  std::string level = "info";
  app.add_option("--log-level", level, "debug, info, warn, error or off (logs go to stderr)")
      ->check(CLI::IsMember({"debug", "info", "warn", "error", "off"}));
  app.parse_complete_callback([&] {
    const core::LogLevel lv = level == "debug"   ? core::LogLevel::kDebug
                              : level == "warn"  ? core::LogLevel::kWarn
                              : level == "error" ? core::LogLevel::kError
                              : level == "off"   ? core::LogLevel::kOff
                                                 : core::LogLevel::kInfo;
    core::SetLogLevel(lv);
  });

  apps::CommandContext ctx;
  apps::RegisterInfoCommand(app, ctx);
  apps::RegisterRpcCommand(app, ctx);
  apps::RegisterStereoCommand(app, ctx);
  apps::RegisterSimulateCommand(app, ctx);
  apps::RegisterOrientCommand(app, ctx);
  apps::RegisterEvalCommand(app, ctx);
  apps::RegisterOrthoCommand(app, ctx);
  apps::RegisterDsmCommand(app, ctx);
  apps::RegisterFuseCommand(app, ctx);
  apps::RegisterRunCommand(app, ctx);
  apps::RegisterExperimentCommand(app, ctx);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  return ctx.exit_code;
}
