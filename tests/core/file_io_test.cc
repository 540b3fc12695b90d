// core::WriteFileAtomic and core::RemoveUnlessKept: complete or absent, errors with the OS reason.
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

}  // namespace
}  // namespace sat2dsm::core
