// Visibility BVH operations: query, split (replace a leaf by a subtree), merge (remove
// leaves), and bottom-up refit (paper §4.2, Algorithms 1 and 2).
#include "vbvh.h"

#include <algorithm>
#include <climits>
#include <cstdint>
#include <utility>

namespace tv {

namespace {
bool overlaps(const VbvhNode& n, int k, const Box& b) {
  return n.x0[k] < b.x1 && b.x0 < n.x1[k] && n.y0[k] < b.y1 && b.y0 < n.y1[k];
}
Box join(const Box& a, const Box& b) {
  return Box{std::min(a.x0, b.x0), std::min(a.y0, b.y0), std::max(a.x1, b.x1), std::max(a.y1, b.y1)};
}
}  // namespace

void Vbvh::reset(Ring window, double window_zmax) {
  nodes_.clear();
  polys_.clear();
  free_nodes_.clear();
  free_polys_.clear();
  VisiblePolygon p{std::move(window), -1, kTreeRoot, window_zmax};
  root_ = ~new_poly(std::move(p));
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
  }
  if (ref >= 0) {
    nodes_[ref].parent = parent;
    nodes_[ref].slot = slot;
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
  if (leaf_count() == 0) return;
  if (root_ < 0) {
    const VisiblePolygon& p = polys_[~root_];
    if (bounds(p.ring).overlaps(box) && !(p.zmax < zmin)) polys.push_back(~root_);
    return;
  }
  // The stack holds nodes and polygons (as ~id), so polygons come out in depth-first
  // order, left before right.
  std::vector<std::int32_t>& stack = stack_;
  stack.clear();
  stack.push_back(root_);
  while (!stack.empty()) {
    const std::int32_t ref = stack.back();
    stack.pop_back();
    if (ref < 0) {
      polys.push_back(~ref);
      continue;
    }
    const VbvhNode& n = nodes_[ref];
    // Touching boxes share no area; a subtree entirely in front of the triangle hides it.
    for (int k = 1; k >= 0; --k) {
      if (overlaps(n, k, box) && !(n.zmax[k] < zmin)) stack.push_back(n.child[k]);
    }
  }
}

std::int32_t Vbvh::build(std::vector<VisiblePolygon>& pieces, std::size_t lo, std::size_t hi,
                         std::vector<std::int32_t>* made, Box& box, double& zmax) {
  if (hi - lo == 1) {
    box = bounds(pieces[lo].ring);
    zmax = pieces[lo].zmax;
    const std::int32_t id = new_poly(std::move(pieces[lo]));
    if (made) made->push_back(id);
    return ~id;
  }
  const std::size_t mid = (lo + hi) / 2;
  const std::int32_t id = new_node();
  Box bl, br;
  double zl, zr;
  const std::int32_t l = build(pieces, lo, mid, made, bl, zl);
  const std::int32_t r = build(pieces, mid, hi, made, br, zr);
  attach(id, 0, l, bl, zl);
  attach(id, 1, r, br, zr);
  box = join(bl, br);
  zmax = std::max(zl, zr);
  return id;
}

void Vbvh::replace(std::int32_t poly, std::vector<VisiblePolygon>& pieces, std::vector<std::int32_t>* made) {
  std::int32_t parent, slot;
  location(poly, parent, slot);
  polys_[poly].node = -1;
  polys_[poly].ring.clear();
  free_polys_.push_back(poly);
  Box box;
  double zmax;
  const std::int32_t ref = build(pieces, 0, pieces.size(), made, box, zmax);
  attach(parent, slot, ref, box, zmax);
  refit(parent);
}

void Vbvh::set_leaf(std::int32_t poly, VisiblePolygon contents) {
  std::int32_t parent, slot;
  location(poly, parent, slot);
  contents.node = polys_[poly].node;
  polys_[poly] = std::move(contents);
  if (parent < 0) return;
  const VisiblePolygon& p = polys_[poly];
  attach(parent, slot, ~poly, bounds(p.ring), p.zmax);
  refit(parent);
}

void Vbvh::remove(std::int32_t poly) {
  std::int32_t parent, slot;
  location(poly, parent, slot);
  polys_[poly].node = -1;
  polys_[poly].ring.clear();
  free_polys_.push_back(poly);
  if (parent < 0) {  // the last polygon: the tree is empty (leaf_count() is 0)
    nodes_.clear();
    free_nodes_.clear();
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

void Vbvh::refit(std::int32_t id) {
  // Stop where a box and depth bound come out unchanged: nothing above can change.
  while (id >= 0) {
    const VbvhNode& n = nodes_[id];
    const std::int32_t parent = n.parent;
    if (parent < 0) return;
    double zmax;
    const Box b = node_box(id, zmax);
    VbvhNode& p = nodes_[parent];
    const int s = n.slot;
    if (p.x0[s] == b.x0 && p.y0[s] == b.y0 && p.x1[s] == b.x1 && p.y1[s] == b.y1 && p.zmax[s] == zmax) return;
    p.x0[s] = std::int32_t(b.x0), p.y0[s] = std::int32_t(b.y0), p.x1[s] = std::int32_t(b.x1), p.y1[s] = std::int32_t(b.y1);
    p.zmax[s] = zmax;
    id = parent;
  }
}

void Vbvh::rebuild() {
  std::vector<std::int32_t> ids;
  ids.reserve(std::size_t(leaf_count()));
  rebuild_boxes_.resize(polys_.size());
  for (std::size_t i = 0; i < polys_.size(); ++i) {
    if (polys_[i].node < 0) continue;
    ids.push_back(std::int32_t(i));
    rebuild_boxes_[i] = bounds(polys_[i].ring);
  }
  if (ids.empty()) return;
  nodes_.clear();
  free_nodes_.clear();
  Box box;
  double zmax;
  const std::int32_t ref = build_balanced(ids, 0, ids.size(), box, zmax);
  attach(-1, 0, ref, box, zmax);
}

std::int32_t Vbvh::build_balanced(std::vector<std::int32_t>& ids, std::size_t lo, std::size_t hi, Box& box,
                                  double& zmax) {
  if (hi - lo == 1) {
    box = rebuild_boxes_[ids[lo]];
    zmax = polys_[ids[lo]].zmax;
    return ~ids[lo];
  }
  // Split at the median centre along the longer axis of the centres' extent.
  i64 x0 = INT64_MAX, y0 = INT64_MAX, x1 = INT64_MIN, y1 = INT64_MIN;
  for (std::size_t i = lo; i < hi; ++i) {
    const Box& b = rebuild_boxes_[ids[i]];
    const i64 cx = (b.x0 >> 1) + (b.x1 >> 1), cy = (b.y0 >> 1) + (b.y1 >> 1);
    x0 = std::min(x0, cx), x1 = std::max(x1, cx), y0 = std::min(y0, cy), y1 = std::max(y1, cy);
  }
  const bool by_x = (x1 - x0) >= (y1 - y0);
  const std::size_t mid = (lo + hi) / 2;
  std::nth_element(ids.begin() + std::ptrdiff_t(lo), ids.begin() + std::ptrdiff_t(mid),
                   ids.begin() + std::ptrdiff_t(hi), [&](std::int32_t a, std::int32_t b) {
                     const Box& A = rebuild_boxes_[a];
                     const Box& B = rebuild_boxes_[b];
                     return by_x ? (A.x0 >> 1) + (A.x1 >> 1) < (B.x0 >> 1) + (B.x1 >> 1)
                                 : (A.y0 >> 1) + (A.y1 >> 1) < (B.y0 >> 1) + (B.y1 >> 1);
                   });
  const std::int32_t id = new_node();
  Box bl, br;
  double zl, zr;
  const std::int32_t l = build_balanced(ids, lo, mid, bl, zl);
  const std::int32_t r = build_balanced(ids, mid, hi, br, zr);
  attach(id, 0, l, bl, zl);
  attach(id, 1, r, br, zr);
  box = join(bl, br);
  zmax = std::max(zl, zr);
  return id;
}

int Vbvh::depth(std::int32_t poly) const {
  const std::int32_t node = polys_[poly].node;
  if (node == kTreeRoot) return 0;
  int d = 1;
  for (std::int32_t n = nodes_[node].parent; n >= 0; n = nodes_[n].parent) ++d;
  return d;
}

}  // namespace tv
