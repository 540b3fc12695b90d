// Atomic small-file writes (temporary name, fsync, rename) with checked errors.
#include "core/file_io.h"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>

#include "core/log.h"

namespace sat2dsm::core {

std::string TempPathFor(const std::string& path) {
  return path + ".tmp." + std::to_string(::getpid());
}

namespace {

Status OsFailure(const std::string& path, const char* step, int err) {
  return Status::Failure(path + ": cannot " + step + " (" + std::strerror(err) +
                         "); check that the folder exists, is writable and has free space");
}

}  // namespace

Status WriteFileAtomic(const std::string& path, std::string_view bytes) {
  const std::string tmp = TempPathFor(path);
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) return OsFailure(path, "create the file", errno);
  int err = 0;
  const char* step = "write";
  for (size_t done = 0; done < bytes.size() && err == 0;) {
    const ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      err = n < 0 ? errno : EIO;
      break;
    }
    done += static_cast<size_t>(n);
  }
  if (err == 0 && ::fsync(fd) != 0) {
    err = errno;
    step = "flush the file to disk";
  }
  if (::close(fd) != 0 && err == 0) {
    err = errno;
    step = "close the file";
  }
  if (err == 0 && std::rename(tmp.c_str(), path.c_str()) != 0) {
    err = errno;
    step = "rename the temporary file into place";
  }
  if (err != 0) {
    ::unlink(tmp.c_str());
    return OsFailure(path, step, err);
  }
  return Status::Ok();
}

RemoveUnlessKept::~RemoveUnlessKept() {
  if (kept_) return;
  std::error_code ec;
  std::filesystem::remove(path_, ec);
}

Result<FolderLock> FolderLock::Acquire(const std::string& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return OsFailure(dir, "open the output folder to lock it", errno);
  if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const int err = errno;
    ::close(fd);
    if (err == EWOULDBLOCK)
      return Status::Failure(dir +
                             ": another sat2dsm process is writing into this folder (it holds "
                             "the folder's lock); wait for it to finish or choose another --out");
    // A filesystem without locks (some FUSE and network mounts) must not stop the run.
    if (err == ENOLCK || err == EOPNOTSUPP || err == ENOSYS || err == EINVAL) {
      LogWarn("output",
              "{}: the filesystem cannot lock the folder ({}); a second run into it "
              "would not be stopped",
              dir, std::strerror(err));
      return FolderLock(-1);
    }
    return OsFailure(dir, "lock the output folder", err);
  }
  return FolderLock(fd);
}

FolderLock& FolderLock::operator=(FolderLock&& other) noexcept {
  if (this != &other) {
    if (fd_ >= 0) ::close(fd_);
    fd_ = other.fd_;
    other.fd_ = -1;
  }
  return *this;
}

FolderLock::~FolderLock() {
  if (fd_ >= 0) ::close(fd_);  // closing the last descriptor releases the flock
}

}  // namespace sat2dsm::core
