// Canonical edge lines: an open-addressing hash table over the edges (a node-based
// std::unordered_map, one allocation per edge, cost a sixth of a whole dragon run), and a
// second pass that checks its tag matches with the cache misses fetched ahead.
#include "edge_lines.h"

#include <algorithm>
#include <cmath>
#include <cstring>

namespace tv {

namespace {

// An edge's endpoints in lexicographic order, so both faces' copies compare equal. Adding
// 0.0 turns -0.0 into +0.0: the two are equal coordinates, and the hash reads bits.
struct EdgeKey {
  double x0, y0, x1, y1;
  EdgeKey(const double* p, const double* q) {
    const bool swap = q[0] < p[0] || (q[0] == p[0] && q[1] < p[1]);
    const double* a = swap ? q : p;
    const double* b = swap ? p : q;
    x0 = a[0] + 0.0, y0 = a[1] + 0.0, x1 = b[0] + 0.0, y1 = b[1] + 0.0;
  }
  bool operator==(const EdgeKey& o) const { return x0 == o.x0 && y0 == o.y0 && x1 == o.x1 && y1 == o.y1; }
  // Mesh coordinates share most of their bits, so a plain xor collides: each word is
  // folded in by a multiply, and a splitmix64 finaliser spreads the result (a full
  // splitmix64 per word cost twice the multiplies; classes of the 100k dragon 14.8 ->
  // 13.1 ms).
  std::uint64_t hash() const {
    std::uint64_t h = 0x9e3779b97f4a7c15ull;
    for (double v : {x0, y0, x1, y1}) {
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
};

EdgeKey edge_key(const double* tri, std::int64_t id) {
  const double* v = tri + 9 * (id / 3);
  const int e = int(id % 3);
  return EdgeKey(v + 3 * e, v + 3 * ((e + 1) % 3));
}

// Whether fixed-point p lies exactly on the line a -> b. A double evaluation decides
// most cases: coordinates are at most 2^31, so each product is within 2^11 of exact.
bool on_line(const Point& a, const Point& b, const Point& p) {
  const double d = double(b.x - a.x) * double(p.y - a.y) - double(b.y - a.y) * double(p.x - a.x);
  if (std::fabs(d) > 8192.0) return false;
  return orient(a, b, p) == 0;
}

// One pass over the edges. With `verify`, a tag match is checked against the key re-read
// from the triangles, and probing goes on past a mismatch: exact. Without, a tag match is
// taken as the class and checked afterwards (verify_classes): the re-read is a cache miss
// at random, a third of this function's time, and a later pass can fetch it ahead.
template <bool verify>
void find_classes(const double* tri, std::int64_t n, const std::vector<Point>& window, std::vector<std::int32_t>& canon) {
  const int k = int(window.size());
  canon.resize(std::size_t(3 * n));
  std::size_t cap = 16;
  while (cap < std::size_t(4 * n)) cap <<= 1;  // load factor at most 3/4 (a mesh: 3/8)
  // Slot: the hash's high 32 bits as a tag, then the id of the class's first edge + 1
  // (0 = empty). The key itself is re-read from the triangles on a tag match.
  std::vector<std::uint64_t> slots(cap, 0);
  const std::size_t mask = cap - 1;
  // The table is read at random: hash a few triangles ahead and fetch their slots early,
  // keeping the hashes (a ring of kAhead triangles) so each is computed once.
  constexpr std::int64_t kAhead = 16;
  std::uint64_t ahead[kAhead][3];
  auto hash_ahead = [&](std::int64_t t) {
    const double* v = tri + 9 * t;
    for (int e = 0; e < 3; ++e) {
      const std::uint64_t h = EdgeKey(v + 3 * e, v + 3 * ((e + 1) % 3)).hash();
      ahead[t % kAhead][e] = h;
      __builtin_prefetch(&slots[std::size_t(h) & mask]);
    }
  };
  for (std::int64_t t = 0; t < std::min(n, kAhead); ++t) hash_ahead(t);
  for (std::int64_t t = 0; t < n; ++t) {
    std::uint64_t hashes[3] = {ahead[t % kAhead][0], ahead[t % kAhead][1], ahead[t % kAhead][2]};
    if (t + kAhead < n) hash_ahead(t + kAhead);
    const double* v = tri + 9 * t;
    for (int e = 0; e < 3; ++e) {
      const std::int64_t id = 3 * t + e;
      const double* p = v + 3 * e;
      const double* q = v + 3 * ((e + 1) % 3);
      const bool in_guard = within_guard(p) && within_guard(q);
      if (in_guard) {
        const Point a{to_fixed(p[0]), to_fixed(p[1])}, b{to_fixed(q[0]), to_fixed(q[1])};
        int on_window = -1;
        for (int w = 0; w < k && on_window < 0 && a != b; ++w) {
          const Point& c = window[w];
          const Point& d = window[(w + 1) % k];
          if (on_line(c, d, a) && on_line(c, d, b)) on_window = w;
        }
        if (on_window >= 0) {
          canon[id] = std::int32_t(3 * n + on_window);
          continue;
        }
      }
      const std::uint64_t h = hashes[e];
      const std::uint64_t tag = h >> 32;
      std::size_t s = std::size_t(h) & mask;
      for (;; s = (s + 1) & mask) {
        const std::uint64_t slot = slots[s];
        if (slot == 0) {
          slots[s] = (tag << 32) | std::uint64_t(id + 1);
          canon[id] = std::int32_t(id);
          break;
        }
        const std::int64_t first = std::int64_t(slot & 0xffffffffull) - 1;
        if ((slot >> 32) == tag && (!verify || edge_key(tri, first) == EdgeKey(p, q))) {
          canon[id] = std::int32_t(first);
          break;
        }
      }
    }
  }
}

// Whether every edge taken into another's class by its tag alone has that edge's key.
bool verify_classes(const double* tri, std::int64_t n, const std::vector<std::int32_t>& canon) {
  constexpr std::int64_t kAhead = 64;  // edges: fetch the other edge's triangle early
  const std::int64_t m = 3 * n;
  for (std::int64_t id = 0; id < m; ++id) {
    if (id + kAhead < m) {
      const std::int64_t ahead = canon[std::size_t(id + kAhead)];
      if (ahead < id + kAhead) __builtin_prefetch(tri + 9 * (ahead / 3) + 3 * (ahead % 3));
    }
    const std::int64_t first = canon[std::size_t(id)];
    if (first >= id || first >= m) continue;  // its own class, or a window edge
    if (!(edge_key(tri, first) == edge_key(tri, id))) return false;
  }
  return true;
}

}  // namespace

void canonical_edge_lines(const double* tri, std::int64_t n, const std::vector<Point>& window,
                          std::vector<std::int32_t>& canon) {
  // Tags are 32 bits, so a wrong match comes about once in 10^4 dragon-sized beams: then
  // the exact pass is run instead.
  find_classes<false>(tri, n, window, canon);
  if (!verify_classes(tri, n, canon)) find_classes<true>(tri, n, window, canon);
}

}  // namespace tv
