// Visibility BVH operations: query, split (replace a leaf by a subtree), merge (remove
// leaves), and bottom-up refit (paper §4.2, Algorithms 1 and 2).
#include "vbvh.h"

#include <algorithm>
#include <climits>
#include <cstdlib>
#include <limits>
#include <cstdint>
#include <utility>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

namespace tv {

namespace {
bool overlaps(const VbvhNode& n, int k, const Box& b) {
  return n.x0[k] < b.x1 && b.x0 < n.x1[k] && n.y0[k] < b.y1 && b.y0 < n.y1[k];
}
Box join(const Box& a, const Box& b) {
  return Box{std::min(a.x0, b.x0), std::min(a.y0, b.y0), std::max(a.x1, b.x1), std::max(a.y1, b.y1)};
}
}  // namespace

void Vbvh::clear(const Box& area, int background_cells, int cover_cells) {
  nodes_.clear();
  polys_.clear();
  free_nodes_.clear();
  free_polys_.clear();
  root_ = kNoRoot;
  background_in_tree_ = background_cells == 0;
  background_.reset(area, std::max(background_cells, 1), cover_cells);
}

void Vbvh::reset(Ring window, double window_zmax, int background_cells, int cover_cells) {
  clear(bounds(window), background_cells, cover_cells);
  place(new_poly(VisiblePolygon{std::move(window), -1, -1, window_zmax}));
}

void Vbvh::reset(std::vector<Ring>& uncovered, const Box& area, double window_zmax, int background_cells,
                 int cover_cells) {
  clear(area, background_cells, cover_cells);
  for (Ring& r : uncovered) place(new_poly(VisiblePolygon{std::move(r), -1, -1, window_zmax}));
}

double Vbvh::zmax() const {
  if (background_.size() > 0) return std::numeric_limits<double>::infinity();
  if (root_ == kNoRoot) return -std::numeric_limits<double>::infinity();
  return root_ < 0 ? polys_[~root_].zmax : std::max(nodes_[root_].zmax[0], nodes_[root_].zmax[1]);
}

void Vbvh::place(std::int32_t poly) {
  if (polys_[poly].owner < 0 && !background_in_tree_) {
    polys_[poly].node = kBackground;
    background_.add(poly, polys_[poly].ring);
  } else {
    insert_leaf(poly);
  }
}

void Vbvh::insert_leaf(std::int32_t poly) {
  const VisiblePolygon& p = polys_[poly];
  const Box b = bounds(p.ring);
  cover(b, p.zmax);
  if (root_ == kNoRoot) {
    attach(-1, 0, ~poly, b, p.zmax);
    return;
  }
  // Beside the covered leaf the last query met (a neighbour of the triangle being
  // inserted, so of this piece), when there is one: a rebuild rebalances later. Else
  // down from the root, each step into the child whose box grows least in area (ties:
  // the smaller box), as in incremental BVH construction. The leaf and the new polygon
  // become the two children of a new node there.
  auto area = [](const Box& x) { return double(x.x1 - x.x0) * double(x.y1 - x.y0); };
  std::int32_t parent = -1, slot = 0, ref = root_;
  Box at;
  double at_z;
  const std::int32_t near = near_;
  near_ = poly;  // the triangle's next piece goes beside this one
  if (near >= 0 && std::size_t(near) < polys_.size() && near != poly && polys_[near].node >= 0 &&
      polys_[near].node != kBackground && polys_[near].node != kTreeRoot) {
    location(near, parent, slot);
    const VbvhNode& n = nodes_[parent];
    at = Box{n.x0[slot], n.y0[slot], n.x1[slot], n.y1[slot]};
    at_z = n.zmax[slot];
    ref = ~near;
  } else if (ref >= 0) {
    at = node_box(ref, at_z);
  } else {
    at = bounds(polys_[~ref].ring);
    at_z = polys_[~ref].zmax;
  }
  while (ref >= 0) {
    const VbvhNode& n = nodes_[ref];
    int best = 0;
    double best_grow = 0.0, best_area = 0.0;
    for (int k = 0; k < 2; ++k) {
      const Box c{n.x0[k], n.y0[k], n.x1[k], n.y1[k]};
      const double a = area(c), grow = area(join(c, b)) - a;
      if (k == 0 || grow < best_grow || (grow == best_grow && a < best_area)) {
        best = k;
        best_grow = grow;
        best_area = a;
      }
    }
    at = Box{n.x0[best], n.y0[best], n.x1[best], n.y1[best]};
    at_z = n.zmax[best];
    parent = ref;
    slot = best;
    ref = n.child[best];
  }
  const std::int32_t id = new_node();
  attach(id, 0, ref, at, at_z);
  attach(id, 1, ~poly, b, p.zmax);
  attach(parent, slot, id, join(at, b), std::max(at_z, p.zmax));
  refit(parent);
}

void Vbvh::unhang(std::int32_t poly) {
  if (polys_[poly].node == kBackground) {
    background_.remove(poly);
    return;
  }
  std::int32_t parent, slot;
  location(poly, parent, slot);
  if (parent < 0) {
    root_ = kNoRoot;
    return;
  }
  const VbvhNode& p = nodes_[parent];
  const int s = 1 - slot;
  const std::int32_t sibling = p.child[s];
  const Box box{p.x0[s], p.y0[s], p.x1[s], p.y1[s]};
  const double zmax = p.zmax[s];
  const std::int32_t grand = p.parent, grand_slot = p.slot;
  free_nodes_.push_back(parent);
  attach(grand, grand_slot, sibling, box, zmax);
  refit(grand);
}

std::int32_t Vbvh::new_node() {
  if (!free_nodes_.empty()) {
    std::int32_t i = free_nodes_.back();
    free_nodes_.pop_back();
    return i;
  }
  nodes_.push_back(VbvhNode{});
  return std::int32_t(nodes_.size() - 1);
}

std::int32_t Vbvh::new_poly(VisiblePolygon&& p) {
  if (!free_polys_.empty()) {
    std::int32_t i = free_polys_.back();
    free_polys_.pop_back();
    polys_[i] = std::move(p);
    return i;
  }
  polys_.push_back(std::move(p));
  return std::int32_t(polys_.size() - 1);
}

void Vbvh::attach(std::int32_t parent, std::int32_t slot, std::int32_t ref, const Box& box, double zmax) {
  if (parent < 0) {
    root_ = ref;
  } else {
    VbvhNode& n = nodes_[parent];
    n.child[slot] = ref;
    // Exact: every coordinate inside the window (|u| <= 1) is at most 2^30.
    n.x0[slot] = std::int32_t(box.x0), n.y0[slot] = std::int32_t(box.y0);
    n.x1[slot] = std::int32_t(box.x1), n.y1[slot] = std::int32_t(box.y1);
    n.zmax[slot] = zmax;
    n.height[slot] = std::int8_t(height(ref));
  }
  if (ref >= 0) {
    nodes_[ref].parent = parent;
    nodes_[ref].slot = std::int16_t(slot);
  } else {
    polys_[~ref].node = parent < 0 ? kTreeRoot : parent;
  }
}

Box Vbvh::node_box(std::int32_t id, double& zmax) const {
  const VbvhNode& n = nodes_[id];
  zmax = std::max(n.zmax[0], n.zmax[1]);
  return Box{std::min(n.x0[0], n.x0[1]), std::min(n.y0[0], n.y0[1]), std::max(n.x1[0], n.x1[1]),
             std::max(n.y1[0], n.y1[1])};
}

void Vbvh::location(std::int32_t poly, std::int32_t& parent, std::int32_t& slot) const {
  const std::int32_t node = polys_[poly].node;
  parent = node == kTreeRoot ? -1 : node;
  slot = parent < 0 ? 0 : (nodes_[parent].child[0] == ~poly ? 0 : 1);
}

void Vbvh::query(const Box& box, double zmin, std::vector<std::int32_t>& polys) const {
  polys.clear();
  // The uncovered window is behind everything: no depth bound applies to it.
  const bool hidden = !background_in_tree_ && background_.query(box, zmin, polys);
  near_ = -1;
  if (root_ == kNoRoot || hidden) return;
  if (root_ < 0) {
    const VisiblePolygon& p = polys_[~root_];
    if (bounds(p.ring).overlaps(box) && !(p.zmax < zmin)) polys.push_back(~root_);
    return;
  }
  const std::size_t first_covered = polys.size();
  // The stack holds nodes and polygons (as ~id), so polygons come out in depth-first
  // order, left before right.
  // A raw stack: the pushes below are stores and adds, not branches on the tests.
  std::vector<std::int32_t>& stack = stack_;
  if (stack.size() < 64) stack.resize(64);
  std::size_t top = 0;
  stack[top++] = root_;
#if defined(__SSE2__)
  // Both children at once: a node's boxes are int32 lanes (x0[0], x0[1], y0[0], y0[1])
  // and (x1[0], x1[1], y1[0], y1[1]), tested against the query box in the same lanes.
  // The box is clamped to int32 first: the nodes' coordinates lie in the window, within
  // [-2^30, 2^30], so clamping a coordinate beyond int32 changes no comparison.
  auto clamp32 = [](i64 v) { return std::int32_t(std::clamp<i64>(v, INT32_MIN, INT32_MAX)); };
  const std::int32_t bx0 = clamp32(box.x0), by0 = clamp32(box.y0), bx1 = clamp32(box.x1), by1 = clamp32(box.y1);
  const __m128i q_hi = _mm_set_epi32(by1, by1, bx1, bx1), q_lo = _mm_set_epi32(by0, by0, bx0, bx0);
  const __m128d z_min = _mm_set1_pd(zmin);
#endif
  while (top > 0) {
    const std::int32_t ref = stack[--top];
    if (ref < 0) {
      polys.push_back(~ref);
      continue;
    }
    const VbvhNode& n = nodes_[ref];
    // Touching boxes share no area; a subtree entirely in front of the triangle hides it.
#if defined(__SSE2__)
    const __m128i lo = _mm_loadu_si128(reinterpret_cast<const __m128i*>(n.x0));
    const __m128i hi = _mm_loadu_si128(reinterpret_cast<const __m128i*>(n.x1));
    const int meet = _mm_movemask_ps(_mm_castsi128_ps(_mm_and_si128(_mm_cmpgt_epi32(q_hi, lo), _mm_cmpgt_epi32(hi, q_lo))));
    const int in_front = _mm_movemask_pd(_mm_cmplt_pd(_mm_loadu_pd(n.zmax), z_min));
    const unsigned pass = unsigned(meet & (meet >> 2) & ~in_front);  // bit k: child k
#else
    unsigned pass = 0;
    for (int k = 0; k < 2; ++k) pass |= unsigned(overlaps(n, k, box) && !(n.zmax[k] < zmin)) << k;
#endif
    if (top + 2 > stack.size()) stack.resize(2 * stack.size());
    std::int32_t* const st = stack.data();
    st[top] = n.child[1];  // child 0 on top: depth first, left before right
    top += (pass >> 1) & 1;
    st[top] = n.child[0];
    top += pass & 1;
  }
  if (polys.size() > first_covered) near_ = polys[first_covered];
}

std::int32_t Vbvh::build(std::vector<VisiblePolygon>& pieces, std::size_t lo, std::size_t hi, Box& box,
                         double& zmax) {
  if (hi - lo == 1) {
    box = bounds(pieces[lo].ring);
    zmax = pieces[lo].zmax;
    cover(box, zmax);
    return ~new_poly(std::move(pieces[lo]));
  }
  const std::size_t mid = (lo + hi) / 2;
  const std::int32_t id = new_node();
  Box bl, br;
  double zl, zr;
  const std::int32_t l = build(pieces, lo, mid, bl, zl);
  const std::int32_t r = build(pieces, mid, hi, br, zr);
  attach(id, 0, l, bl, zl);
  attach(id, 1, r, br, zr);
  box = join(bl, br);
  zmax = std::max(zl, zr);
  return id;
}

void Vbvh::replace(std::int32_t poly, std::vector<VisiblePolygon>& pieces) {
  bool all_covered = !pieces.empty();
  for (const VisiblePolygon& p : pieces) all_covered &= p.owner >= 0;
  if (polys_[poly].node == kBackground || (!all_covered && !background_in_tree_)) {
    // Pieces of the uncovered window: those a triangle now covers go into the tree, the
    // rest into the background grid.
    unhang(poly);
    polys_[poly].node = -1;
    polys_[poly].ring.clear();
    free_polys_.push_back(poly);
    for (VisiblePolygon& p : pieces) place(new_poly(std::move(p)));
    return;
  }
  std::int32_t parent, slot;
  location(poly, parent, slot);
  polys_[poly].node = -1;
  polys_[poly].ring.clear();
  free_polys_.push_back(poly);
  Box box;
  double zmax;
  const std::int32_t ref = build(pieces, 0, pieces.size(), box, zmax);
  attach(parent, slot, ref, box, zmax);
  refit(parent);
}

void Vbvh::set_leaf(std::int32_t poly, VisiblePolygon contents) {
  if (polys_[poly].node == kBackground || (contents.owner < 0 && !background_in_tree_)) {
    unhang(poly);
    polys_[poly] = std::move(contents);
    place(poly);
    return;
  }
  std::int32_t parent, slot;
  location(poly, parent, slot);
  contents.node = polys_[poly].node;
  polys_[poly] = std::move(contents);
  const VisiblePolygon& p = polys_[poly];
  const Box b = bounds(p.ring);
  cover(b, p.zmax);
  if (parent < 0) return;
  attach(parent, slot, ~poly, b, p.zmax);
  refit(parent);
}

void Vbvh::remove(std::int32_t poly) {
  unhang(poly);
  polys_[poly].node = -1;
  polys_[poly].ring.clear();
  free_polys_.push_back(poly);
}

void Vbvh::refit(std::int32_t id) {
  // Stop where a box, depth bound and height come out unchanged: nothing above changes.
  while (id >= 0) {
    // Splits and merges replace leaves in place, so the tree deepens where the image is
    // busy; rotations keep every node's children within one level of each other.
    for (int k = 0; k < 8 && std::abs(nodes_[id].height[0] - nodes_[id].height[1]) > 1; ++k) rotate(id);
    const VbvhNode& n = nodes_[id];
    const std::int32_t parent = n.parent;
    if (parent < 0) return;
    const std::int8_t h = std::int8_t(1 + std::max(n.height[0], n.height[1]));
    double zmax;
    const Box b = node_box(id, zmax);
    VbvhNode& p = nodes_[parent];
    const int s = n.slot;
    if (p.height[s] == h && p.x0[s] == b.x0 && p.y0[s] == b.y0 && p.x1[s] == b.x1 && p.y1[s] == b.y1 &&
        p.zmax[s] == zmax)
      return;
    p.x0[s] = std::int32_t(b.x0), p.y0[s] = std::int32_t(b.y0), p.x1[s] = std::int32_t(b.x1), p.y1[s] = std::int32_t(b.y1);
    p.zmax[s] = zmax;
    p.height[s] = h;
    id = parent;
  }
}

void Vbvh::rotate(std::int32_t a) {
  VbvhNode& A = nodes_[a];
  const int sb = A.height[0] > A.height[1] ? 0 : 1, sc = 1 - sb;
  const std::int32_t b = A.child[sb];
  const VbvhNode& B = nodes_[b];
  const Box box_c{A.x0[sc], A.y0[sc], A.x1[sc], A.y1[sc]};
  const double z_c = A.zmax[sc];
  const std::int32_t ref_c = A.child[sc];
  // B keeps up its taller child (d); the other (e) pairs with C. Between two equally
  // tall ones, the one whose box joins C's into the smaller box pairs with it.
  const int h0 = B.height[0], h1 = B.height[1];
  int kd = h0 > h1 ? 0 : 1;
  if (h0 == h1) {
    auto area = [](const Box& x) { return double(x.x1 - x.x0) * double(x.y1 - x.y0); };
    const Box j0 = join(Box{B.x0[0], B.y0[0], B.x1[0], B.y1[0]}, box_c);
    const Box j1 = join(Box{B.x0[1], B.y0[1], B.x1[1], B.y1[1]}, box_c);
    kd = area(j0) <= area(j1) ? 1 : 0;
  }
  const int ke = 1 - kd;
  const Box box_d{B.x0[kd], B.y0[kd], B.x1[kd], B.y1[kd]}, box_e{B.x0[ke], B.y0[ke], B.x1[ke], B.y1[ke]};
  const double z_d = B.zmax[kd], z_e = B.zmax[ke];
  const std::int32_t ref_d = B.child[kd], ref_e = B.child[ke];
  attach(b, 0, ref_e, box_e, z_e);
  attach(b, 1, ref_c, box_c, z_c);
  attach(a, sb, ref_d, box_d, z_d);
  attach(a, sc, b, join(box_e, box_c), std::max(z_e, z_c));
}

void Vbvh::rebuild() {
  // The build sorts compact (centre, id) records, not ids into the boxes: partitioning
  // through an indirection read the boxes at random, half of the rebuild's time.
  std::vector<RebuildItem>& items = rebuild_items_;
  items.clear();
  rebuild_boxes_.resize(polys_.size());
  for (std::size_t i = 0; i < polys_.size(); ++i) {
    if (polys_[i].node < 0 || polys_[i].node == kBackground) continue;
    const Box b = bounds(polys_[i].ring);
    rebuild_boxes_[i] = b;
    items.push_back(RebuildItem{std::int32_t((b.x0 >> 1) + (b.x1 >> 1)), std::int32_t((b.y0 >> 1) + (b.y1 >> 1)),
                                std::int32_t(i)});
  }
  nodes_.clear();
  free_nodes_.clear();
  background_.clear_cover();  // build_balanced covers the live polygons again
  if (items.empty()) {
    root_ = kNoRoot;
    return;
  }
  Box box;
  double zmax;
  const std::int32_t ref = build_balanced(items, 0, items.size(), box, zmax);
  attach(-1, 0, ref, box, zmax);
}

std::int32_t Vbvh::build_balanced(std::vector<RebuildItem>& items, std::size_t lo, std::size_t hi, Box& box,
                                  double& zmax) {
  if (hi - lo == 1) {
    const std::int32_t id = items[lo].id;
    box = rebuild_boxes_[id];
    zmax = polys_[id].zmax;
    cover(box, zmax);
    return ~id;
  }
  // Split at the median centre along the longer axis of the centres' extent.
  std::int32_t x0 = INT32_MAX, y0 = INT32_MAX, x1 = INT32_MIN, y1 = INT32_MIN;
  for (std::size_t i = lo; i < hi; ++i) {
    const RebuildItem& it = items[i];
    x0 = std::min(x0, it.cx), x1 = std::max(x1, it.cx), y0 = std::min(y0, it.cy), y1 = std::max(y1, it.cy);
  }
  const bool by_x = i64(x1) - x0 >= i64(y1) - y0;
  const std::size_t mid = (lo + hi) / 2;
  std::nth_element(items.begin() + std::ptrdiff_t(lo), items.begin() + std::ptrdiff_t(mid),
                   items.begin() + std::ptrdiff_t(hi), [by_x](const RebuildItem& a, const RebuildItem& b) {
                     return by_x ? a.cx < b.cx : a.cy < b.cy;
                   });
  const std::int32_t id = new_node();
  Box bl, br;
  double zl, zr;
  const std::int32_t l = build_balanced(items, lo, mid, bl, zl);
  const std::int32_t r = build_balanced(items, mid, hi, br, zr);
  attach(id, 0, l, bl, zl);
  attach(id, 1, r, br, zr);
  box = join(bl, br);
  zmax = std::max(zl, zr);
  return id;
}

}  // namespace tv
