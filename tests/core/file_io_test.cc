// core::WriteFileAtomic, core::RemoveUnlessKept and core::FolderLock: complete or absent, one
// writer per folder, errors with the OS reason.
#include "core/file_io.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "tests/test_support.h"

namespace sat2dsm::core {
namespace {

namespace fs = std::filesystem;

std::string ReadAll(const std::string& path) {
  std::ifstream f(path);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

TEST(FileIo, WriteFileAtomicReplacesAndLeavesNoTemporary) {
  testing::TempDir d;
  const std::string path = d / "report.json";
  ASSERT_TRUE(WriteFileAtomic(path, "first\n").ok());
  ASSERT_TRUE(WriteFileAtomic(path, std::string(100000, 'x')).ok());
  EXPECT_EQ(ReadAll(path), std::string(100000, 'x'));
  EXPECT_FALSE(fs::exists(TempPathFor(path)));
  size_t files = 0;
  for ([[maybe_unused]] const auto& e : fs::directory_iterator(d.path())) ++files;
  EXPECT_EQ(files, 1u);
}

TEST(FileIo, WriteFileAtomicNamesTheFileAndTheOsError) {
  testing::TempDir d;
  const std::string file = d / "file";
  ASSERT_TRUE(WriteFileAtomic(file, "x").ok());
  // A folder that cannot exist (its parent is a file): fails as root too.
  EXPECT_EQ(WriteFileAtomic(file + "/out.json", "{}").message(),
            file +
                "/out.json: cannot create the file (Not a directory); check that the folder "
                "exists, is writable and has free space");
  // The target is a folder: the rename fails and the temporary file is removed.
  fs::create_directories(d / "dir/inner");
  EXPECT_EQ(WriteFileAtomic(d / "dir", "{}").message(),
            d / "dir" +
                ": cannot rename the temporary file into place (Is a directory); check that the "
                "folder exists, is writable and has free space");
  EXPECT_FALSE(fs::exists(TempPathFor(d / "dir")));
}

TEST(FileIo, RemoveUnlessKept) {
  testing::TempDir d;
  ASSERT_TRUE(WriteFileAtomic(d / "a.tif", "a").ok());
  ASSERT_TRUE(WriteFileAtomic(d / "b.tif", "b").ok());
  { RemoveUnlessKept a(d / "a.tif"); }
  {
    RemoveUnlessKept b(d / "b.tif");
    b.Keep();
  }
  EXPECT_FALSE(fs::exists(d / "a.tif"));
  EXPECT_TRUE(fs::exists(d / "b.tif"));
}

TEST(FileIo, FolderLockAdmitsOneHolderAtATime) {
  testing::TempDir d;
  const std::string dir = d / "out";
  fs::create_directories(dir);
  const std::string busy = dir +
                           ": another sat2dsm process is writing into this folder (it holds the "
                           "folder's lock); wait for it to finish or choose another --out";
  {
    Result<FolderLock> first = FolderLock::Acquire(dir);
    ASSERT_TRUE(first.ok()) << first.status().message();
    // flock conflicts between open file descriptions, so a second holder in this process is
    // refused exactly as another process would be.
    const Result<FolderLock> second = FolderLock::Acquire(dir);
    ASSERT_FALSE(second.ok());
    EXPECT_EQ(second.status().message(), busy);
    // A moved lock is still held.
    const FolderLock moved = std::move(first).value();
    EXPECT_EQ(FolderLock::Acquire(dir).status().message(), busy);
  }
  // Released with its holder; the folder holds nothing new.
  EXPECT_TRUE(FolderLock::Acquire(dir).ok());
  EXPECT_TRUE(fs::is_empty(dir));
  EXPECT_EQ(FolderLock::Acquire(d / "missing").status().message(),
            d / "missing" +
                ": cannot open the output folder to lock it (No such file or directory); check "
                "that the folder exists, is writable and has free space");
}

}  // namespace
}  // namespace sat2dsm::core
