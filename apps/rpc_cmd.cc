// sat2dsm rpc project|localize IMAGE: ground <-> image through the image's RPC.
#include "apps/commands.h"

namespace sat2dsm::apps {
void RegisterRpcCommand(CLI::App& app, CommandContext& ctx) {
  (void)app;
  (void)ctx;
}
}  // namespace sat2dsm::apps
