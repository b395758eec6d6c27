#include <cstdio>

#include "harness.hpp"

namespace th {
std::vector<Case>& registry() {
  static std::vector<Case> cases;
  return cases;
}
int g_failures = 0;
int g_checks = 0;
}  // namespace th

int main() {
  int failed_cases = 0;
  for (const th::Case& c : th::registry()) {
    const int before = th::g_failures;
    c.fn();
    const bool ok = th::g_failures == before;
    if (!ok) ++failed_cases;
    std::printf("%s %s\n", ok ? "PASS" : "FAIL", c.name);
  }
  std::printf("%zu tests, %d checks, %d failed checks, %d failed tests\n", th::registry().size(),
              th::g_checks, th::g_failures, failed_cases);
  return failed_cases == 0 ? 0 : 1;
}
