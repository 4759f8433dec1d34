// std::max / std::min of doubles as one SSE2 instruction each, with the same answers.
//
// GCC compiles std::max(a, b) = (a < b) ? b : a on doubles to a branch: maxsd answers
// otherwise for equal zeros and NaN, so it may not use it. Where the operands are data
// (a box's place along a ray, a vertex's side of a line), that branch is mispredicted
// often. maxsd(x, y) = x > y ? x : y, so maxsd(b, a) is exactly std::max(a, b), and
// minsd(b, a) exactly std::min(a, b) = (b < a) ? b : a, NaN and signed zeros included.
#pragma once

#include <algorithm>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

namespace tv {

inline double max_of(double a, double b) {
#if defined(__SSE2__)
  return _mm_cvtsd_f64(_mm_max_sd(_mm_set_sd(b), _mm_set_sd(a)));
#else
  return std::max(a, b);
#endif
}

inline double min_of(double a, double b) {
#if defined(__SSE2__)
  return _mm_cvtsd_f64(_mm_min_sd(_mm_set_sd(b), _mm_set_sd(a)));
#else
  return std::min(a, b);
#endif
}

}  // namespace tv
