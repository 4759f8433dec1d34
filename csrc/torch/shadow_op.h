// The shadow-beam glue that the scene BVH's custom class calls (scene_bvh_op.cpp): its
// method shadow_beam_polygons runs stage 2 with the tree itself (csrc/core/shadow_beams.h).
#pragma once

#include <torch/torch.h>

#include <tuple>

#include "core/scene_bvh.h"

namespace tvt {

// (directions, offsets, beam, face, provenance, pieces, piece_beam), as the op
// torchvec::shadow_beam_polygons returns them.
using ShadowPolygonTensors =
    std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>;

// torchvec::shadow_beam_polygons without hit lists: each beam queries `bvh` (built over
// `triangles`, same coordinates) itself. `far` is required.
ShadowPolygonTensors shadow_beam_polygons_traced(
    const tv::SceneBvh& bvh, const at::Tensor& triangles, const at::Tensor& emitter, const at::Tensor& points,
    const at::Tensor& normals, const at::Tensor& own_face, const at::Tensor& beam_point, const at::Tensor& beam_light,
    const at::Tensor& frame, const at::Tensor& window, const at::Tensor& hull, const at::Tensor& hull_size,
    const at::Tensor& near, const at::Tensor& far, bool subtract, const c10::optional<at::Tensor>& closed,
    const c10::optional<at::Tensor>& neighbors, const c10::optional<at::Tensor>& interior_boxes);

// The same beams run for their per-beam statistics [B, tv::kBeamStatColumns] (float64,
// csrc/core/shadow_beams.h names the columns); the polygons are dropped.
at::Tensor shadow_beam_statistics_traced(
    const tv::SceneBvh& bvh, const at::Tensor& triangles, const at::Tensor& emitter, const at::Tensor& points,
    const at::Tensor& normals, const at::Tensor& own_face, const at::Tensor& beam_point, const at::Tensor& beam_light,
    const at::Tensor& frame, const at::Tensor& window, const at::Tensor& hull, const at::Tensor& hull_size,
    const at::Tensor& near, const at::Tensor& far, bool subtract, const c10::optional<at::Tensor>& closed,
    const c10::optional<at::Tensor>& neighbors, const c10::optional<at::Tensor>& interior_boxes);

}  // namespace tvt
