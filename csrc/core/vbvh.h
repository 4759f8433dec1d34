// The Visibility BVH (paper §4.2): a binary tree whose leaves are the visible convex
// polygons of a beam, with bounding boxes and a depth bound on every node.
//
// Beyond the paper, every node also stores the farthest depth of the visible surfaces
// below it (the "depth slab" the paper's §8 suggests). A triangle that starts behind that
// depth is hidden in the whole subtree, so occluded triangles are rejected near the root
// instead of being clipped against every leaf they overlap.
//
// In big beams the uncovered window (owner -1) is not in the tree but in a BackgroundGrid
// (see there why): the tree holds the covered polygons, whose depth bounds prune, and a
// query asks both. A polygon's `node` says where it is: an internal node, kTreeRoot,
// kBackground.
//
// Layout: an internal node holds both children's boxes and depth bounds (one cache line),
// and a leaf is not a node but a polygon referenced from its parent. A query then loads
// only the nodes it descends into, not every child it rejects: the traversal is bound by
// memory latency, and this halves its loads.
#pragma once

#include <algorithm>
#include <climits>
#include <cstdint>
#include <vector>

#include "background_grid.h"
#include "big_vector.h"
#include "convex_polygon.h"

namespace tv {

struct VisiblePolygon {
  Ring ring;
  std::int32_t owner;  // front-most input triangle, -1 for the uncovered window
  std::int32_t node;   // internal node holding it, Vbvh::kTreeRoot when it is the whole tree,
                       // Vbvh::kBackground when the background grid holds it, -1 once removed
  double zmax;         // farthest depth of the owner's plane over the ring
};

// Child k of an internal node: child[k] >= 0 is an internal node, child[k] < 0 is the
// polygon ~child[k]. Boxes are exact: coordinates inside the window fit in 32 bits.
struct alignas(64) VbvhNode {
  std::int32_t x0[2], y0[2], x1[2], y1[2];
  double zmax[2];
  std::int32_t child[2];
  std::int32_t parent;  // -1 for the root
  std::int16_t slot;       // which child of the parent it is
  std::int8_t height[2];   // of the children's subtrees (a polygon's is 0), for rebalancing
};

class Vbvh {
 public:
  static constexpr std::int32_t kTreeRoot = INT32_MAX;
  static constexpr std::int32_t kBackground = INT32_MAX - 1;

  // `background_cells`: cells per side of the background grid (more for bigger beams),
  // 0 to keep the uncovered window in the tree (small beams: one less structure to
  // keep up); `cover_cells`: cells per side of the depth bound.
  void reset(Ring window, double window_zmax, int background_cells, int cover_cells);
  // The same with the uncovered window given as pieces (moved from) that tile `area`.
  void reset(std::vector<Ring>& uncovered, const Box& area, double window_zmax, int background_cells, int cover_cells);

  // Polygons whose box overlaps `box` and whose visible depth may be behind `zmin`.
  void query(const Box& box, double zmin, std::vector<std::int32_t>& polys) const;

  // True when query(box, zmin) surely finds nothing, told from the background grid's
  // depth bound and lists alone (big beams; false when the tree holds the window).
  bool meets_nothing(const Box& box, double zmin) const {
    return !background_in_tree_ && background_.meets_nothing(box, zmin);
  }

  // Replace polygon `poly` by a balanced subtree of new polygons (paper Fig. 4); the
  // pieces' rings are moved from.
  void replace(std::int32_t poly, std::vector<VisiblePolygon>& pieces);
  // Remove a polygon; its sibling takes the parent's place.
  void remove(std::int32_t poly);
  // Give polygon `poly` new contents in the same place, and refit the boxes above it.
  void set_leaf(std::int32_t poly, VisiblePolygon contents);
  // Rebuild a balanced tree over the current covered leaves (median splits). Splits and
  // merges replace leaves in place, and the covered pieces of the uncovered window are
  // hung beside a neighbour, so the tree deepens where the image is busy; rotations keep
  // it balanced in height, and a rebuild whenever the leaf count has doubled restores
  // its spatial order (without, insertion in mesh or random order is a third slower).
  void rebuild();
  std::int64_t leaf_count() const { return std::int64_t(polys_.size() - free_polys_.size()); }
  // Leaves in the tree: the covered polygons.
  std::int64_t tree_leaf_count() const { return leaf_count() - background_.size(); }

  // Farthest visible depth over the whole window (the root's depth bound): a triangle
  // whose nearest point is behind it is hidden everywhere.
  double zmax() const;
  VisiblePolygon& poly(std::int32_t id) { return polys_[id]; }
  const BigVector<VisiblePolygon>& polygons() const { return polys_; }
  bool alive(std::int32_t poly) const { return polys_[poly].node >= 0; }

 private:
  // Empty the tree and the background grid over `area` (see reset).
  void clear(const Box& area, int background_cells, int cover_cells);
  std::int32_t new_node();
  std::int32_t new_poly(VisiblePolygon&& p);
  // Make `ref` (a node, or ~polygon) child `slot` of `parent` (-1: the root), with its box.
  void attach(std::int32_t parent, std::int32_t slot, std::int32_t ref, const Box& box, double zmax);
  // Box and depth bound of everything under internal node `id`.
  Box node_box(std::int32_t id, double& zmax) const;
  // Propagate a change of node `id`'s children to the boxes and heights above it,
  // rebalancing on the way (AVL-style rotations, see rotate).
  void refit(std::int32_t id);
  int height(std::int32_t ref) const {
    return ref >= 0 ? 1 + std::max(nodes_[ref].height[0], nodes_[ref].height[1]) : 0;
  }
  // Node `id`'s taller child (a node) gives its taller child to `id` and takes `id`'s
  // other child in exchange: one step closer to balance, and no box above `id` changes.
  void rotate(std::int32_t id);
  struct RebuildItem {
    std::int32_t cx, cy;  // box centre, halved coordinates
    std::int32_t id;      // polygon
  };
  std::int32_t build_balanced(std::vector<RebuildItem>& items, std::size_t lo, std::size_t hi, Box& box, double& zmax);
  std::int32_t build(std::vector<VisiblePolygon>& pieces, std::size_t lo, std::size_t hi, Box& box, double& zmax);
  // Hang polygon `poly` (covered) in the tree: beside the covered leaf the last query met
  // (a neighbour), else beside the leaf found from the root by least box enlargement.
  void insert_leaf(std::int32_t poly);
  // Raise the depth bound of the cells under a covered polygon (none is kept, and none
  // consulted, while the uncovered window is in the tree).
  void cover(const Box& box, double zmax) {
    if (!background_in_tree_) background_.cover(box, zmax);
  }
  // Put polygon `poly` where its owner says: the tree, or the background grid.
  void place(std::int32_t poly);
  // Take polygon `poly` out of the background grid or the tree (its sibling takes the
  // parent's place), leaving the polygon itself alone.
  void unhang(std::int32_t poly);
  // Where polygon `poly` hangs: its parent (-1 for the root) and slot.
  void location(std::int32_t poly, std::int32_t& parent, std::int32_t& slot) const;

  BigVector<VbvhNode> nodes_;
  BigVector<VisiblePolygon> polys_;
  std::vector<std::int32_t> free_nodes_, free_polys_;
  static constexpr std::int32_t kNoRoot = INT32_MIN;  // an empty tree
  std::int32_t root_ = kNoRoot;  // a node, ~polygon, or kNoRoot
  BackgroundGrid background_;
  bool background_in_tree_ = false;
  mutable std::vector<std::int32_t> stack_;
  mutable std::int32_t near_ = -1;  // a covered leaf the last query met, or -1
  std::vector<Box> rebuild_boxes_;
  std::vector<RebuildItem> rebuild_items_;
};

}  // namespace tv
