// Status and Result<T>: how errors cross module boundaries. Invariant violations throw
// core::Error; nothing in the engine aborts the process.
#pragma once

#include <stdexcept>
#include <string>
#include <utility>
#include <variant>

namespace sat2dsm::core {

// Exception for broken invariants and unrecoverable input errors. The message must say what
// went wrong, where (file, tile, option) and what the user can do about it.
class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& message) : std::runtime_error(message) {}
};

class Status {
 public:
  Status() = default;
  static Status Ok() { return Status(); }
  static Status Failure(std::string message) { return Status(std::move(message)); }

  bool ok() const { return !failed_; }
  const std::string& message() const { return message_; }
  // Throws core::Error when not ok; for callers that cannot continue.
  void ThrowIfError() const {
    if (failed_) throw Error(message_);
  }

 private:
  explicit Status(std::string message) : failed_(true), message_(std::move(message)) {}
  bool failed_ = false;
  std::string message_;
};

template <typename T>
class Result {
 public:
  Result(T value) : v_(std::move(value)) {}      // NOLINT(google-explicit-constructor)
  Result(Status error) : v_(std::move(error)) {  // NOLINT(google-explicit-constructor)
    if (std::get<Status>(v_).ok()) throw Error("internal: Result built from an ok Status");
  }

  bool ok() const { return std::holds_alternative<T>(v_); }
  Status status() const { return ok() ? Status::Ok() : std::get<Status>(v_); }
  const std::string& message() const {
    static const std::string kEmpty;
    return ok() ? kEmpty : std::get<Status>(v_).message();
  }

  // Accessors throw core::Error carrying the failure message when there is no value.
  const T& value() const& {
    Check();
    return std::get<T>(v_);
  }
  T& value() & {
    Check();
    return std::get<T>(v_);
  }
  T&& value() && {
    Check();
    return std::get<T>(std::move(v_));
  }
  const T* operator->() const { return &value(); }
  T* operator->() { return &value(); }
  const T& operator*() const& { return value(); }
  T& operator*() & { return value(); }

 private:
  void Check() const {
    if (!ok()) throw Error(std::get<Status>(v_).message());
  }
  std::variant<T, Status> v_;
};

}  // namespace sat2dsm::core
