// Canonical edge lines: an open-addressing hash table over the edges asked for, keyed by
// their endpoints' exact coordinates.
#include "edge_lines.h"

#include <cmath>
#include <cstring>

namespace tv {

namespace {

// A bound on the rounding of the double cross product below: differences are at most
// D = 2 kGuardUnits = 2^34, so each product (<= D^2) is within D^2 2^-53 of exact and
// the difference (<= 2 D^2) rounds by at most as much again.
constexpr double kOnLineSlack = 4.0 * (2.0 * kGuardUnits) * (2.0 * kGuardUnits) * 0x1p-53;

// Whether fixed-point p lies exactly on the line a -> b. A double evaluation decides
// most cases (beyond kOnLineSlack it cannot be zero); orient decides the rest.
bool on_line(const Point& a, const Point& b, const Point& p) {
  const double d = double(b.x - a.x) * double(p.y - a.y) - double(b.y - a.y) * double(p.x - a.x);
  if (std::fabs(d) > kOnLineSlack) return false;
  return orient(a, b, p) == 0;
}

// Mesh coordinates share most of their bits, so a plain xor collides: each word is folded
// in by a multiply, and a splitmix64 finaliser spreads the result.
std::uint64_t hash_of(double x0, double y0, double x1, double y1) {
  std::uint64_t h = 0x9e3779b97f4a7c15ull;
  for (const double v : {x0, y0, x1, y1}) {
    std::uint64_t bits;
    std::memcpy(&bits, &v, sizeof bits);
    h = (h ^ bits) * 0xbf58476d1ce4e5b9ull;
    h ^= h >> 29;
  }
  h ^= h >> 30;
  h *= 0xbf58476d1ce4e5b9ull;
  h ^= h >> 27;
  h *= 0x94d049bb133111ebull;
  h ^= h >> 31;
  return h;
}

}  // namespace

void EdgeLines::reset(const double* tri, std::int64_t n, const std::vector<Point>& window, const Box* box_window) {
  tri_ = tri;
  n_ = n;
  window_ = &window;
  window_is_box_ = box_window != nullptr;
  if (box_window) window_box_ = *box_window;
  canon_.assign(std::size_t(3 * n), -1);
  live_ = 0;
  if (++epoch_ == 0) {  // wrapped: every slot would look live again
    for (Slot& s : slots_) s.epoch = 0;
    epoch_ = 1;
  }
  if (slots_.empty()) slots_.assign(1024, Slot{0, 0, 0, 0, -1, 0});
}

EdgeLines::Slot EdgeLines::key_of(const double* p, const double* q, std::int32_t id, std::uint32_t epoch) {
  // Endpoints in lexicographic order, so both faces' copies compare equal. Adding 0.0
  // turns -0.0 into +0.0: the two are equal coordinates, and the hash reads bits.
  const bool swap = q[0] < p[0] || (q[0] == p[0] && q[1] < p[1]);
  const double* lo = swap ? q : p;
  const double* hi = swap ? p : q;
  return Slot{lo[0] + 0.0, lo[1] + 0.0, hi[0] + 0.0, hi[1] + 0.0, id, epoch};
}

void EdgeLines::prefetch(std::int64_t t) const {
  __builtin_prefetch(&canon_[std::size_t(3 * t)]);
  const double* v = tri_ + 9 * t;
  const std::size_t mask = slots_.size() - 1;
  for (int e = 0; e < 3; ++e) {
    const Slot k = key_of(v + 3 * e, v + 3 * ((e + 1) % 3), -1, 0);
    __builtin_prefetch(&slots_[std::size_t(hash_of(k.x0, k.y0, k.x1, k.y1)) & mask]);
  }
}

std::size_t EdgeLines::find(const Slot& key) const {
  const std::size_t mask = slots_.size() - 1;
  for (std::size_t s = std::size_t(hash_of(key.x0, key.y0, key.x1, key.y1)) & mask;; s = (s + 1) & mask) {
    const Slot& slot = slots_[s];
    if (slot.epoch != epoch_) return s;
    if (slot.x0 == key.x0 && slot.y0 == key.y0 && slot.x1 == key.x1 && slot.y1 == key.y1) return s;
  }
}

void EdgeLines::grow() {
  BigVector<Slot> old(slots_.size() * 2, Slot{0, 0, 0, 0, -1, 0});
  old.swap(slots_);
  for (const Slot& s : old)
    if (s.epoch == epoch_) slots_[find(s)] = s;
}

std::int32_t EdgeLines::classify(std::int32_t line) {
  const double* v = tri_ + 9 * (line / 3);
  const int e = line % 3;
  const double* p = v + 3 * e;
  const double* q = v + 3 * ((e + 1) % 3);
  std::int32_t& canon = canon_[std::size_t(line)];
  if (within_guard(p) && within_guard(q)) {
    const Point a = rounded_corner(p), b = rounded_corner(q);
    const std::vector<Point>& window = *window_;
    const int k = int(window.size());
    auto strictly_inside = [&](const Point& u) {
      return u.x > window_box_.x0 && u.x < window_box_.x1 && u.y > window_box_.y0 && u.y < window_box_.y1;
    };
    const bool on_no_window_line = window_is_box_ && (strictly_inside(a) || strictly_inside(b));
    for (int w = 0; w < k && a != b && !on_no_window_line; ++w) {
      const Point& c = window[w];
      const Point& d = window[(w + 1) % k];
      if (on_line(c, d, a) && on_line(c, d, b)) return canon = std::int32_t(3 * n_ + w);
    }
  }
  const Slot key = key_of(p, q, line, epoch_);
  if (2 * (live_ + 1) > slots_.size()) grow();  // load factor at most 1/2
  Slot& slot = slots_[find(key)];
  if (slot.epoch != epoch_) {
    slot = key;
    ++live_;
  }
  return canon = slot.id;
}

}  // namespace tv
