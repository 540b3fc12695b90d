// libFuzzer target for the config loader (core::ConfigSchema::LoadYamlText and Set): the checks are
// testing::CheckFuzzConfigInput (config_fuzz_check.h); a broken one aborts with its reason.
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>

#include "tests/fuzz/config_fuzz_check.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string broken = sat2dsm::testing::CheckFuzzConfigInput(
      std::string(reinterpret_cast<const char*>(data), size));
  if (!broken.empty()) {
    std::fprintf(stderr, "fuzz_config: %s\n", broken.c_str());
    std::abort();
  }
  return 0;
}
