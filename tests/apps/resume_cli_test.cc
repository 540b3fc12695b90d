// --resume on the real binary: `sat2dsm ortho` SIGKILLed 10 times at random points of its tile
// loop, each time resumed, then compared bit for bit with an uninterrupted run; `dsm` and `fuse`
// once; a resume with other settings refused.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>
#include <thread>

#include "core/gdal_io.h"
#include "tests/apps/run_scene.h"
#include "tests/apps/tiny_scene.h"
#include "tests/pixel_bits.h"
#include "tests/test_support.h"

extern char** environ;

namespace sat2dsm {
namespace {

namespace fs = std::filesystem;

// Whole records in the tile journal `journal` (0 when absent): those whose bytes are all written.
// A record is one write(2), but the file grows page by page while it is copied, so a size that
// has grown is only a record begun (a kill then tears it and the resume drops it). The layout is
// tiling/tile_journal.cc's: the header line, then per record a 24-byte RecordHeader {uint32
// magic, uint32 layers, int64 tile, uint64 checksum}, `layers` uint32 compressed sizes, the
// payloads. A resumed run cuts a torn tail off and appends there, so counting from the start stays
// right across runs.
int WholeRecords(const std::string& journal) {
  std::error_code ec;
  const uintmax_t size = fs::exists(journal, ec) ? fs::file_size(journal, ec) : 0;
  std::ifstream f(journal, std::ios::binary);
  std::string header;
  if (ec || !std::getline(f, header) || f.eof()) return 0;
  int n = 0;
  for (uintmax_t at = header.size() + 1;; ++n) {
    uint32_t head[6];  // magic, layers, tile (2 words), checksum (2 words)
    f.seekg(static_cast<std::streamoff>(at));
    if (!f.read(reinterpret_cast<char*>(head), sizeof head) || head[1] > 16) return n;
    std::vector<uint32_t> sizes(head[1]);
    if (!f.read(reinterpret_cast<char*>(sizes.data()),
                static_cast<std::streamsize>(sizes.size() * sizeof(uint32_t))))
      return n;
    at += sizeof head + sizes.size() * sizeof(uint32_t);
    for (const uint32_t b : sizes) at += b;
    if (at > size) return n;
  }
}

// Starts `sat2dsm ARGS` (split at spaces; stdout and stderr to the file `log`) and SIGKILLs it
// `extra` after the journal `journal` holds `records` more whole records (tiles finished in this
// run) than at the start, so the kill lands inside the tile loop; with no journal, `extra` after
// the start. When the file `cut_short`, absent at the start, appears before that time, the kill
// comes at once. Returns true when the kill ended it (false: it finished first).
bool SpawnAndKill(const std::string& args, const std::string& journal,
                  std::chrono::microseconds extra, int records, const std::string& cut_short,
                  const std::string& log) {
  std::vector<std::string> words = {SAT2DSM_BINARY};
  std::istringstream in(args);
  for (std::string w; in >> w;) words.push_back(w);
  std::vector<char*> argv;
  for (std::string& w : words) argv.push_back(w.data());
  argv.push_back(nullptr);
  const int records0 = journal.empty() ? 0 : WholeRecords(journal);
  const bool watch = !cut_short.empty() && !fs::exists(cut_short);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addopen(&fa, 1, log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_adddup2(&fa, 1, 2);
  pid_t pid = 0;
  EXPECT_EQ(posix_spawn(&pid, argv[0], &fa, nullptr, argv.data(), environ), 0);
  posix_spawn_file_actions_destroy(&fa);
  int status = 0;
  // Until this run's tiles are journaled (or the run ends).
  while (!journal.empty() && WholeRecords(journal) < records0 + records) {
    if (waitpid(pid, &status, WNOHANG) == pid) return false;
    std::this_thread::sleep_for(std::chrono::microseconds(500));
  }
  const auto deadline = std::chrono::steady_clock::now() + extra;
  while (std::chrono::steady_clock::now() < deadline && !(watch && fs::exists(cut_short))) {
    if (waitpid(pid, &status, WNOHANG) == pid) return false;
    std::this_thread::sleep_for(std::chrono::microseconds(500));
  }
  kill(pid, SIGKILL);
  waitpid(pid, &status, 0);
  return WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL;
}

// SpawnAndKill, its output checked for a sanitizer report as RunCli checks a run's: the killed
// runs do most of the work, so a report in them would otherwise pass unseen (the asan and tsan
// presets' builds).
bool RunAndKill(const std::string& args, const std::string& journal,
                std::chrono::microseconds extra, int records = 1,
                const std::string& cut_short = "") {
  testing::TempDir tmp;
  const std::string log = tmp / "out.txt";
  const bool killed = SpawnAndKill(args, journal, extra, records, cut_short, log);
  std::ifstream f(log);
  const std::string out((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  EXPECT_FALSE(testing::HasSanitizerReport(out))
      << "sanitizer report from: sat2dsm " << args << (killed ? " (killed)" : "") << "\n"
      << out;
  return killed;
}

nlohmann::json Report(const std::string& path) {
  std::ifstream f(path);
  return nlohmann::json::parse(f);
}

TEST(ResumeCli, OrthoSurvivesTenKillsBitIdentical) {
  const std::string image = testing::DataPath("pleiades-s2p/pair/img_01.tif");
  const std::string dem = testing::DataPath("pleiades-s2p/pair/s2p_dsm.tif");
  SAT2DSM_REQUIRE_FILE(image);
  SAT2DSM_REQUIRE_FILE(dem);
  testing::TempDir dir;
  // 721 x 739 px in 64-px tiles: 12 x 12 = 144 tiles, about 5 ms each on one core.
  const std::string base = "ortho " + image + " --dem " + dem + " --tile-size 64 --no-progress";
  const std::string ref = dir / "ref.tif", out = dir / "out.tif";
  testing::CommandResult r = testing::RunCli(base + " --threads 1 --out " + ref);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const std::string journal = out + ".partial.tiles";
  std::mt19937 rng(17);
  int killed = 0;
  for (int i = 0; i < 10; ++i) {
    // Increasing random delays after the run's first tile: up to 2, 4, ... 20 ms.
    const auto extra =
        std::chrono::microseconds(std::uniform_int_distribution<int>(0, 2000 * (i + 1))(rng));
    killed += RunAndKill(base + " --threads 2 --resume --out " + out, journal, extra);
    ASSERT_FALSE(fs::exists(out)) << "run " << i << " finished before its kill";
    ASSERT_TRUE(fs::exists(journal));
  }
  EXPECT_EQ(killed, 10);
  // Other settings: refused, the journal kept.
  testing::ExpectCliError(
      base + " --resampling nearest --resume --out " + out,
      journal +
          ": cannot resume: the interrupted run used different settings: the settings "
          "(inputs and options other than --resume, --threads, --memory-budget, "
          "--no-progress); rerun with the same settings, or without --resume to start "
          "afresh");
  ASSERT_TRUE(fs::exists(journal));
  r = testing::RunCli(base + " --threads 2 --resume --out " + out);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const nlohmann::json j = Report(dir / "out.report.json");
  // Each killed run journaled at least one tile; the ten together far fewer than 144.
  EXPECT_GE(j["tiles_skipped"].get<int>(), 10) << j.dump();
  EXPECT_LT(j["tiles_skipped"].get<int>(), 144) << j.dump();
  EXPECT_EQ(j["tiles_resumed"].get<int>() + j["tiles_skipped"].get<int>(), 144);
  std::printf("ortho: %d kills survived, %d of 144 tiles skipped by the final resume\n", killed,
              j["tiles_skipped"].get<int>());
  EXPECT_TRUE(testing::PixelBits(out) == testing::PixelBits(ref));
  EXPECT_FALSE(fs::exists(journal));
  EXPECT_FALSE(fs::exists(out + ".partial.tif"));
}

// The tiny scene's 100 m AOI at 0.5 m: 200 x 200 cells.
const char kTinyGrid[] =
    " --aoi-utm 361950 3796350 362050 3796450 --epsg 32611 --resolution 0.5 --no-progress";

// `base` (a command without --threads and --out) run once on one thread into `dir`/ref.tif,
// then into `dir`/out.tif on `kill_threads` threads, SIGKILLed `extra` after its `records`-th
// journaled tile, resumed on 2 threads and compared bit for bit with the reference; `tiles` in
// all. Returns the tiles the resume skipped (-1 when the resume failed).
int KillOnceAndResume(const std::string& base, const testing::TempDir& dir, int kill_threads,
                      std::chrono::microseconds extra, int records, int tiles) {
  const std::string ref = dir / "ref.tif", out = dir / "out.tif";
  testing::CommandResult r = testing::RunCli(base + " --threads 1 --out " + ref);
  EXPECT_EQ(r.exit_code, 0) << r.out;
  const std::string journal = out + ".partial.tiles";
  EXPECT_TRUE(RunAndKill(base + " --threads " + std::to_string(kill_threads) + " --out " + out,
                         journal, extra, records));
  EXPECT_FALSE(fs::exists(out));
  r = testing::RunCli(base + " --threads 2 --resume --out " + out);
  EXPECT_EQ(r.exit_code, 0) << r.out;
  if (r.exit_code != 0) return -1;
  const nlohmann::json j = Report(dir / "out.report.json");
  EXPECT_EQ(j["tiles"].get<int>(), tiles);
  const int skipped = j["tiles_skipped"].get<int>();
  // At least the journaled tiles, far from all.
  EXPECT_GE(skipped, records) << j.dump();
  EXPECT_LT(skipped, tiles) << j.dump();
  EXPECT_EQ(j["tiles_resumed"].get<int>() + skipped, tiles);
  EXPECT_TRUE(testing::PixelBits(out) == testing::PixelBits(ref));
  return skipped;
}

TEST(ResumeCli, DsmKilledOnceResumesBitIdentical) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir dir;
  const std::string base = "dsm " + s.img(2) + " " + s.img(3) + " --orientation " +
                           s.orientation() + kTinyGrid + " --tile-size 32";
  // 200 x 200 cells in 32-px tiles: 49. Killed 300 ms after its second journaled tile (not after
  // a fixed time: a tile takes 40 ms in release, over 1 s under TSan on a loaded machine), so
  // several more of about 40 ms are done on 2 threads.
  const int skipped = KillOnceAndResume(base, dir, 2, std::chrono::milliseconds(300), 2, 49);
  std::printf("dsm: %d of 49 tiles skipped after the kill\n", skipped);
}

// `fuse` of two pair DSMs killed on one thread right after its second journaled tile (fusion
// tiles of 16 px take well under a millisecond, so there is no time to wait).
TEST(ResumeCli, FuseKilledOnceResumesBitIdentical) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir dir;
  std::string dsms;
  for (const auto& [i, j] : {std::pair{2, 3}, std::pair{3, 4}}) {
    const std::string d = dir / ("pair_" + std::to_string(i) + std::to_string(j) + ".tif");
    const testing::CommandResult r =
        testing::RunCli("dsm " + s.img(i) + " " + s.img(j) + " --orientation " + s.orientation() +
                        " --out " + d + kTinyGrid);
    ASSERT_EQ(r.exit_code, 0) << r.out;
    dsms += d + " ";
  }
  // 200 x 200 cells in 16-px tiles: 13 x 13.
  const int skipped = KillOnceAndResume("fuse " + dsms + "--tile-size 16 --no-progress", dir, 1,
                                        std::chrono::microseconds(0), 2, 169);
  std::printf("fuse: %d of 169 tiles skipped after the kill\n", skipped);
}

}  // namespace
}  // namespace sat2dsm

namespace sat2dsm {
namespace {

// `run` SIGKILLed 10 times (3 at random times from the start, in the planning phases or the dense
// pass; 6 at random times after a dense tile of that run finished; 1 in the orthophoto), resumed
// each time, then compared bit for bit with an uninterrupted run: dsm.tif, count.tif, ortho.tif.
TEST(ResumeCli, RunSurvivesTenKillsBitIdentical) {
  const testing::RunScene& s = testing::Seed2();
  testing::TempDir dir;
  const std::string base = "run " + s.images() + "--resolution 0.5 --lidar-sample " +
                           s.path("truth_sample.tif") +
                           " --no-progress --memory-budget 1G --tile-size 64 --threads 2 --out ";
  const std::string ref = dir / "ref", out = dir / "out";
  const auto t0 = std::chrono::steady_clock::now();
  testing::CommandResult r = testing::RunCli(base + ref);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const double full_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const nlohmann::json ref_report = Report(ref + "/report.json");
  const double planning_s =
      ref_report["phase_wall_seconds"]["plan"].get<double>() +
      ref_report["phase_wall_seconds"]["orientation"].get<double>() +
      ref_report["phase_wall_seconds"]["selection_registration"].get<double>();
  // The common footprint (about 270 x 250 m) at 0.5 m in 64-cell tiles: 9 x 8 = 72 dense tiles,
  // as many orthophoto tiles.
  const int n = ref_report["engine"]["tiles"].get<int>();
  ASSERT_EQ(n, 72);
  const std::string dense = out + "/dsm.tif.partial.tiles",
                    ortho = out + "/ortho.tif.partial.tiles";
  std::mt19937 rng(15);
  int killed = 0;
  for (int i = 0; i < 10; ++i) {
    const std::string args = base + out + (i ? " --resume" : "");
    if (i < 3) {  // anywhere in the planning phases (they take most of a run here)
      // The time is drawn from the reference run's planning; a run that gets more of the
      // machine than it did is killed when its dense pass begins, not after it has finished.
      const int ms = std::uniform_int_distribution<int>(0, static_cast<int>(900 * planning_s))(rng);
      killed += RunAndKill(args, "", std::chrono::milliseconds(ms), 1, dense);
    } else if (i < 9) {  // inside the dense pass: up to 40 ms after one of its tiles finished
      const int us = std::uniform_int_distribution<int>(0, 40000)(rng);
      killed += RunAndKill(args, dense, std::chrono::microseconds(us));
    } else {  // inside the orthophoto, after its first tile
      killed += RunAndKill(args, ortho, std::chrono::microseconds(0));
    }
    ASSERT_FALSE(fs::exists(out + "/report.json")) << "run " << i << " finished before its kill";
    if (i == 5) {  // other settings: refused naming the journal, which is kept
      ASSERT_TRUE(fs::exists(dense));
      testing::ExpectCliError(base + out + " --resume --fusion median",
                              dense +
                                  ": cannot resume: the interrupted run used different "
                                  "settings: the settings (inputs and options other than "
                                  "--resume, --threads, --memory-budget, --no-progress)");
      ASSERT_TRUE(fs::exists(dense));
    }
  }
  EXPECT_EQ(killed, 10);
  ASSERT_TRUE(fs::exists(ortho));   // the last kill was in the orthophoto
  ASSERT_FALSE(fs::exists(dense));  // after the dense pass
  // A resume with other settings after the dense pass: refused too (dsm.tif is kept).
  testing::ExpectCliError(base + out + " --resume --fusion median",
                          out + "/dsm.tif: cannot resume: it was made with other settings");
  const auto t1 = std::chrono::steady_clock::now();
  r = testing::RunCli(base + out + " --resume");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const double resume_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t1).count();
  const nlohmann::json j = Report(out + "/report.json");
  // The dense pass was complete: all its tiles kept; the orthophoto kept at least its first.
  EXPECT_EQ(j["resume"]["dense_tiles_skipped"].get<int>(), n) << j["resume"].dump();
  EXPECT_GE(j["resume"]["ortho_tiles_skipped"].get<int>(), 1) << j["resume"].dump();
  EXPECT_LT(j["resume"]["ortho_tiles_skipped"].get<int>(), n) << j["resume"].dump();
  EXPECT_NE(r.out.find("resumed: 72 of 72 dense tiles and "), std::string::npos) << r.out;
  for (const std::string f : {"dsm.tif", "count.tif", "ortho.tif"})
    EXPECT_TRUE(testing::PixelBits(out + "/" + f) == testing::PixelBits(ref + "/" + f)) << f;
  for (const std::string& f : {dense, ortho, out + "/dsm.tif.partial.tif"})
    EXPECT_FALSE(fs::exists(f)) << f;
  std::printf(
      "run: %d kills survived; the final resume kept %d dense and %d orthophoto tiles; %.1f s "
      "against %.1f s uninterrupted (planning phases %.1f s, recomputed)\n",
      killed, j["resume"]["dense_tiles_skipped"].get<int>(),
      j["resume"]["ortho_tiles_skipped"].get<int>(), resume_s, full_s, planning_s);
}

}  // namespace
}  // namespace sat2dsm
