// A tiny test harness: TEST(name) { CHECK(...); CHECK_EQ(a, b); }. test_main.cpp runs them all.
#pragma once

#include <cstdio>
#include <vector>

namespace th {

struct Case {
  const char* name;
  void (*fn)();
};

std::vector<Case>& registry();
extern int g_failures;
extern int g_checks;

struct Registrar {
  Registrar(const char* name, void (*fn)()) { registry().push_back(Case{name, fn}); }
};

}  // namespace th

#define TEST(name)                                   \
  static void name();                                \
  static th::Registrar registrar_##name(#name, name); \
  static void name()

#define CHECK(cond)                                                            \
  do {                                                                         \
    ++th::g_checks;                                                            \
    if (!(cond)) {                                                             \
      ++th::g_failures;                                                        \
      std::printf("    FAIL %s:%d: CHECK(%s)\n", __FILE__, __LINE__, #cond);   \
    }                                                                          \
  } while (0)

#define CHECK_EQ(a, b)                                                                  \
  do {                                                                                  \
    ++th::g_checks;                                                                     \
    const auto va_ = (a);                                                               \
    const auto vb_ = (b);                                                               \
    if (!(va_ == vb_)) {                                                                \
      ++th::g_failures;                                                                 \
      std::printf("    FAIL %s:%d: %s == %s (%lld vs %lld)\n", __FILE__, __LINE__, #a, #b, \
                  static_cast<long long>(va_), static_cast<long long>(vb_));            \
    }                                                                                   \
  } while (0)
