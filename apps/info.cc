// sat2dsm info IMAGE...: what a user checks first about a set of images.
#include "apps/commands.h"

namespace sat2dsm::apps {
void RegisterInfoCommand(CLI::App& app, CommandContext& ctx) {
  // Filled in by the RPC issue.
  (void)app;
  (void)ctx;
}
}  // namespace sat2dsm::apps
