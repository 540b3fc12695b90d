// The sat2dsm subcommands: each file apps/<name>.cc adds one CLI11 subcommand through a
// Register*Command function declared here; main.cc calls them all.
#pragma once

#include <CLI/CLI.hpp>
#include <functional>

namespace sat2dsm::apps {

struct CommandContext {
  int exit_code = 0;
};

// Runs `body` and turns exceptions into a clear "error: ..." line on stderr and exit code 1.
int RunGuarded(const std::function<int()>& body);

// Sets the callback of `sub` to run `body` guarded, storing the exit code in `ctx`.
inline void SetRunner(CLI::App* sub, CommandContext& ctx, std::function<int()> body) {
  sub->callback([&ctx, body = std::move(body)] { ctx.exit_code = RunGuarded(body); });
}

void RegisterInfoCommand(CLI::App& app, CommandContext& ctx);
void RegisterRpcCommand(CLI::App& app, CommandContext& ctx);
void RegisterStereoCommand(CLI::App& app, CommandContext& ctx);
// Names reserved for later issues; they answer with a clear "not available yet" and exit 2.
void RegisterSimulateCommand(CLI::App& app, CommandContext& ctx);
void RegisterOrientCommand(CLI::App& app, CommandContext& ctx);
void RegisterEvalCommand(CLI::App& app, CommandContext& ctx);
void RegisterOrthoCommand(CLI::App& app, CommandContext& ctx);
void RegisterDsmCommand(CLI::App& app, CommandContext& ctx);
void RegisterFuseCommand(CLI::App& app, CommandContext& ctx);
void RegisterRunCommand(CLI::App& app, CommandContext& ctx);
void RegisterExperimentCommand(CLI::App& app, CommandContext& ctx);

}  // namespace sat2dsm::apps
