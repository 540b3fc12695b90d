// sat2dsm rpc project|localize IMAGE: ground <-> image through the image's RPC, one point per stdin
// line, for scripts and for checking a camera against another tool.
#include <cmath>
#include <cstdio>
#include <iostream>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "apps/commands.h"
#include "core/rpc.h"
#include "core/rpc_io.h"

namespace sat2dsm::apps {
namespace {

constexpr const char* kConvention =
    "Pixel convention: GDAL's, (0,0) = top-left CORNER of the first pixel (the centre of the "
    "first pixel is (0.5, 0.5), i.e. the raw RPC00B result + 0.5). Longitude/latitude in degrees "
    "(WGS84), h in metres above the WGS84 ellipsoid.";

struct RpcArgs {
  std::string image;
  std::string rpc_file;  // overrides the image's own RPC
  double shift_col = 0, shift_row = 0;
  double tolerance_px = 1e-9;
};

core::RpcCamera LoadCamera(const RpcArgs& a) {
  const std::string& from = a.rpc_file.empty() ? a.image : a.rpc_file;
  core::Result<core::RpcCamera> cam = core::LoadRpcCamera(from);
  if (!cam.ok()) throw core::Error(cam.message());
  core::RpcCamera c = std::move(cam).value();
  if (a.shift_col != 0 || a.shift_row != 0)
    c.set_correction(core::ImageCorrection::Shift(a.shift_col, a.shift_row));
  return c;
}

// Reads "a b c" lines (spaces, tabs or commas); blank lines and lines starting with '#' are
// skipped. Calls `batch` with up to kBatch points at a time (with their line numbers).
constexpr size_t kBatch = 1 << 14;

struct Batch {
  std::vector<double> x, y, z;
  std::vector<size_t> line;
  void clear() { x.clear(), y.clear(), z.clear(), line.clear(); }
};

template <typename F>
void ForEachBatch(const char* expected, F&& batch) {
  Batch b;
  std::string text;
  size_t n = 0;
  while (std::getline(std::cin, text)) {
    ++n;
    const size_t first = text.find_first_not_of(" \t\r");
    if (first == std::string::npos || text[first] == '#') continue;
    std::string norm = text;
    for (char& ch : norm)
      if (ch == ',') ch = ' ';
    std::istringstream is(norm);
    double v[3];
    std::string extra;
    if (!(is >> v[0] >> v[1] >> v[2]) || (is >> extra)) {
      if (!b.x.empty()) batch(b);
      std::string shown = text.substr(0, 80);
      while (!shown.empty() && (shown.back() == '\r' || shown.back() == '\n')) shown.pop_back();
      throw core::Error("stdin line " + std::to_string(n) + ": expected '" + expected +
                        "' (3 numbers), got '" + shown + "'");
    }
    b.x.push_back(v[0]), b.y.push_back(v[1]), b.z.push_back(v[2]), b.line.push_back(n);
    if (b.x.size() == kBatch) {
      batch(b);
      b.clear();
    }
  }
  if (!b.x.empty()) batch(b);
}

int RunProject(const RpcArgs& a) {
  const core::RpcCamera cam = LoadCamera(a);
  std::vector<double> col, row;
  ForEachBatch("lon lat h", [&](const Batch& b) {
    col.resize(b.x.size());
    row.resize(b.x.size());
    cam.Project(b.x.data(), b.y.data(), b.z.data(), b.x.size(), col.data(), row.data());
    for (size_t i = 0; i < b.x.size(); ++i) std::printf("%.9f %.9f\n", col[i], row[i]);
  });
  std::fflush(stdout);
  return 0;
}

int RunLocalize(const RpcArgs& a) {
  const core::RpcCamera cam = LoadCamera(a);
  size_t total = 0, failed = 0, first_failed_line = 0;
  ForEachBatch("col row h", [&](const Batch& b) {
    for (size_t i = 0; i < b.x.size(); ++i) {
      const core::LocalizeResult g = cam.Localize(b.x[i], b.y[i], b.z[i], a.tolerance_px);
      ++total;
      if (!g.converged) {
        ++failed;
        if (first_failed_line == 0) first_failed_line = b.line[i];
        std::printf("nan nan\n");
        std::fprintf(stderr, "warning: stdin line %zu: (%g, %g, %g) %s\n", b.line[i], b.x[i],
                     b.y[i], b.z[i],
                     g.outside_domain ? "lies outside the RPC's ground domain (far outside the "
                                        "image): not localised"
                                      : "did not converge: not localised");
        continue;
      }
      std::printf("%.12f %.12f\n", g.lon, g.lat);
    }
  });
  std::fflush(stdout);
  if (failed > 0) {
    std::fprintf(stderr,
                 "error: %zu of %zu points could not be localised (first at stdin line %zu); "
                 "their output lines read 'nan nan'\n",
                 failed, total, first_failed_line);
    return 1;
  }
  return 0;
}

bool EndsWithNoCase(const std::string& s, const std::string& suffix) {
  if (s.size() < suffix.size()) return false;
  for (size_t i = 0; i < suffix.size(); ++i)
    if (std::tolower(static_cast<unsigned char>(s[s.size() - suffix.size() + i])) !=
        std::tolower(static_cast<unsigned char>(suffix[i])))
      return false;
  return true;
}

// Writes the camera (with --shift folded into the offsets) as .RPB or _RPC.TXT, by the suffix.
int RunExport(const RpcArgs& a, const std::string& out) {
  const core::RpcCamera cam = LoadCamera(a);
  const core::RpcCoefficients c = cam.CorrectedCoefficients();
  core::Status s;
  if (EndsWithNoCase(out, ".rpb"))
    s = core::WriteRpb(out, c);
  else if (EndsWithNoCase(out, "_rpc.txt"))
    s = core::WriteRpcTxt(out, c);
  else
    throw core::Error("--out " + out +
                      ": name it <image>.RPB or <image>_RPC.TXT (the format follows the suffix, "
                      "and GDAL finds it beside <image>.tif)");
  if (!s.ok()) throw core::Error(s.message());
  return 0;
}

void AddCommon(CLI::App* sub, RpcArgs& a) {
  sub->add_option("image", a.image,
                  "image with an RPC, or an RPC file (.RPB, _RPC.TXT, DigitalGlobe .XML, DIMAP "
                  "RPC_*.XML, OSSIM .geom, DFC2019 .json)")
      ->required();
  sub->add_option("--rpc", a.rpc_file, "take the RPC from this file instead of the image's own");
  sub->add_option("--shift-col", a.shift_col,
                  "bias correction added to projected columns, pixels (default 0)");
  sub->add_option("--shift-row", a.shift_row,
                  "bias correction added to projected rows, pixels (default 0)");
}

}  // namespace

void RegisterRpcCommand(CLI::App& app, CommandContext& ctx) {
  CLI::App* rpc = app.add_subcommand(
      "rpc",
      std::string("Ground <-> image through an RPC, one point per stdin line. ") + kConvention);
  rpc->require_subcommand(1);
  auto pa = std::make_shared<RpcArgs>();
  CLI::App* project = rpc->add_subcommand(
      "project", std::string("Read 'lon lat h' lines on stdin, write 'col row' lines. Blank "
                             "lines and '#' comments are skipped; commas may separate values. ") +
                     kConvention);
  AddCommon(project, *pa);
  SetRunner(project, ctx, [pa] { return RunProject(*pa); });

  auto la = std::make_shared<RpcArgs>();
  CLI::App* localize = rpc->add_subcommand(
      "localize",
      std::string("Read 'col row h' lines on stdin, write 'lon lat' lines (Newton inversion of "
                  "the RPC at height h). A point that does not converge, or lands outside the "
                  "RPC's ground domain, is written 'nan nan', reported on stderr, and the exit "
                  "code is 1. ") +
          kConvention);
  AddCommon(localize, *la);
  localize
      ->add_option("--tolerance", la->tolerance_px,
                   "convergence threshold on the reprojection residual, pixels (default 1e-9)")
      ->check(CLI::PositiveNumber);
  SetRunner(localize, ctx, [la] { return RunLocalize(*la); });

  auto ea = std::make_shared<RpcArgs>();
  auto out = std::make_shared<std::string>();
  CLI::App* exp = rpc->add_subcommand(
      "export",
      "Write the RPC (with --shift-col/--shift-row folded into its offsets) as a DigitalGlobe "
      ".RPB or an _RPC.TXT file that GDAL reads as the sidecar of an image with the same base "
      "name. Converts any readable RPC format (e.g. .geom, DIMAP, JSON) to these.");
  AddCommon(exp, *ea);
  exp->add_option("--out", *out, "output file: <image>.RPB or <image>_RPC.TXT")->required();
  SetRunner(exp, ctx, [ea, out] { return RunExport(*ea, *out); });
}

}  // namespace sat2dsm::apps
