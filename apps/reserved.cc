// Subcommand names reserved for work that has not landed yet. Each one says so plainly and exits
// with code 2, so scripts never mistake them for a result. An issue that implements one removes it
// from kReserved and registers its own command.
#include <cstdio>
#include <string>
#include <vector>

#include "apps/commands.h"

namespace sat2dsm::apps {

void RegisterReservedCommands(CLI::App& app, CommandContext& ctx) {
  static const std::vector<std::pair<std::string, std::string>> kReserved = {
      {"experiment", "the seed's RMSE versus number-of-images study"},
  };
  for (const auto& [name, what] : kReserved) {
    CLI::App* sub = app.add_subcommand(name, what + " (not available yet)");
    sub->allow_extras();
    SetRunner(sub, ctx, [n = name] {
      std::fprintf(stderr, "error: 'sat2dsm %s' is not available in this version yet\n", n.c_str());
      return 2;
    });
  }
}

}  // namespace sat2dsm::apps
