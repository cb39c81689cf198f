// Tile-based 2D Gaussian rasterizer for the CPU: forward and hand-written backward (float32, OpenMP over tiles).
//
// Math: see dgslam/render/rasterize.py (module docstring) and the shared render spec. In short, per pixel
// front to back in ascending (depth, index): power = -0.5 (a dx^2 + c dy^2) - b dx dy, alpha = min(0.99, o e^power),
// skip if the pixel is outside the Gaussian's square (|dx| > r or |dy| > r), power > 0 or alpha < 1/255; stop
// (without compositing) once T (1 - alpha) < 1e-4.
//
// Layout: 16x16 tiles; each tile keeps per-pixel state in small stack arrays and walks its depth-sorted Gaussian
// list; for every Gaussian only the rows of its square inside the tile are visited, 16 lanes per row (vectorised,
// branch-free). Backward walks the list back to front (3DGS style) from each pixel's last contributor, rebuilding
// T by division, and writes one gradient record per (tile, Gaussian) pair; records are then summed per Gaussian in
// a fixed order, so results do not depend on thread scheduling.
// With AVX-512 the exp polynomial and the accumulations use fused multiply-adds and backward's 1 / (1 - alpha) is
// rcp14 plus one Newton step; the power expression is never fused (-ffp-contract=off), so forward and backward
// make identical skip / termination decisions.
#include <torch/extension.h>

#include <omp.h>

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <numeric>
#include <vector>

namespace {

constexpr int TILE = 16;
constexpr int TPIX = TILE * TILE;
constexpr float ALPHA_MIN = 1.0f / 255.0f;
constexpr float ALPHA_MAX = 0.99f;
constexpr float T_MIN = 1e-4f;
constexpr int NG = 10;
constexpr int PREFETCH = 4;  // Gaussians ahead in a tile list to prefetch  // gradient record per pair: mx, my, a, b, c, o, r, g, b, z

// 16 lanes = one tile row. GCC/Clang vector extensions: the compiler maps them onto whatever SIMD the target has
// (AVX-512: one register, AVX2: two, SSE: four), so the inner loops are vectorised by construction.
typedef float v16f __attribute__((vector_size(64)));
typedef int32_t v16i __attribute__((vector_size(64)));

inline v16f splat(float x) { return v16f{} + x; }
inline v16i splati(int32_t x) { return v16i{} + x; }
inline v16f sel(v16i m, v16f a, v16f b) { return m ? a : b; }
inline v16i seli(v16i m, v16i a, v16i b) { return m ? a : b; }
inline bool any(v16i m) {
  int32_t r = 0;
  for (int i = 0; i < 16; ++i) r |= m[i];
  return r != 0;
}
typedef float v8f __attribute__((vector_size(32)));
typedef float v4f __attribute__((vector_size(16)));
inline float hsum(v16f v) {  // fixed pairwise tree: deterministic
  const v8f a = __builtin_shufflevector(v, v, 0, 1, 2, 3, 4, 5, 6, 7) +
                __builtin_shufflevector(v, v, 8, 9, 10, 11, 12, 13, 14, 15);
  const v4f b = __builtin_shufflevector(a, a, 0, 1, 2, 3) + __builtin_shufflevector(a, a, 4, 5, 6, 7);
  return (b[0] + b[2]) + (b[1] + b[3]);
}

// a * b + c, fused where the target has AVX-512 (one rounding; used only inside exp_nonpos and recip, which forward
// and backward share, so both passes see bit-identical values).
inline v16f fmadd(v16f a, v16f b, v16f c) {
#if defined(__AVX512F__)
  return (v16f)_mm512_fmadd_ps((__m512)a, (__m512)b, (__m512)c);
#else
  return a * b + c;
#endif
}

// 1 / x for x in [0.01, 1] (backward only): AVX-512 rcp14 plus one Newton step (~1 ulp off the division).
inline v16f recip(v16f x) {
#if defined(__AVX512F__)
  const v16f r = (v16f)_mm512_rcp14_ps((__m512)x);
  return fmadd(r, fmadd(-x, r, splat(1.0f)), r);
#else
  return 1.0f / x;
#endif
}

// exp(x) for x <= 0 (Cody-Waite range reduction + Cephes degree-6 polynomial, ~1 ulp). Inputs below -87 are
// clamped (the result is then far below the 1/255 alpha cut-off anyway), positive inputs are clamped to 0.
inline v16f exp_nonpos(v16f x) {
#if defined(__AVX512F__)
  x = (v16f)_mm512_min_ps(_mm512_max_ps((__m512)x, _mm512_set1_ps(-87.0f)), _mm512_setzero_ps());
#else
  x = sel(x < -87.0f, splat(-87.0f), x);
  x = sel(x > 0.0f, splat(0.0f), x);
#endif
  const v16f t = x * 1.44269504088896341f;
  const v16f fi = (t + 12582912.0f) - 12582912.0f;  // round to nearest integer (|t| < 2^22)
  v16f f = x - fi * 0.693359375f;
  f = f + fi * 2.12194440e-4f;
  v16f y = splat(1.9875691500e-4f);
  y = fmadd(y, f, splat(1.3981999507e-3f));
  y = fmadd(y, f, splat(8.3334519073e-3f));
  y = fmadd(y, f, splat(4.1665795894e-2f));
  y = fmadd(y, f, splat(1.6666665459e-1f));
  y = fmadd(y, f, splat(5.0000001201e-1f));
  y = fmadd(y, f * f, f + 1.0f);
  const v16i bits = (__builtin_convertvector(fi, v16i) + 127) << 23;
  return y * (v16f)bits;
}

struct Gauss {  // per-Gaussian data packed for the inner loops (64 bytes)
  float mx, my, a, b, c, o, r, cr, cg, cb, z;
  // Row culling (a conservative pre-test; the per-pixel test stays the authority): alpha >= 1/255 needs
  // a dx^2 + 2 b dx dy + c dy^2 <= 2 ln(255 o) =: thr; per row that is an interval in dx.
  float thr;     // 2 ln(max(255 o, 1)) plus a safety margin
  float negdet;  // b^2 - a c (< 0 for a valid conic)
  float inv_a;   // 1 / a
  int32_t cull;  // 1 when the interval test applies (a > 0, finite values)
  float hx, hy;  // half-extents (pixels) of the bounding box of the 1/255 ellipse, capped at the radius r
};

constexpr float ROW_CULL_MARGIN = 0.05f;  // slack on thr (power units) and on the interval ends (pixels)

// Whether some pixel of tile columns [x_lo, x_hi] in the row at offset dy could pass the alpha cut-off.
inline bool row_may_hit(const Gauss& g, float dy, float x_lo, float x_hi) {
  if (!g.cull) return true;
  const float disc = dy * dy * g.negdet + g.a * g.thr;  // (a dx + b dy)^2 <= disc
  if (disc < 0.0f) return false;
  const float half = std::sqrt(disc) * g.inv_a + ROW_CULL_MARGIN;
  const float centre = g.mx - g.b * dy * g.inv_a;
  return centre + half >= x_lo && centre - half <= x_hi;
}

struct Binning {
  std::vector<int32_t> offsets;  // [n_tiles + 1]
  std::vector<int32_t> ids;      // [pairs], grouped by tile, each tile sorted by (depth, index)
};

struct Range {
  int x0, x1, y0, y1;  // inclusive pixel bounds (conservative superset of the square), empty if x0 > x1
};

// Conservative pixel bounds of a Gaussian: its square |dx|, |dy| <= r cut down to the bounding box of its alpha
// >= 1/255 ellipse (with margin); the per-pixel tests in the tile loops stay the authority.
inline Range pixel_range(const Gauss& g, int W, int H) {
  Range q;
  q.x0 = static_cast<int>(std::max(std::floor(g.mx - g.hx), 0.0f));
  q.x1 = static_cast<int>(std::min(std::ceil(g.mx + g.hx), static_cast<float>(W - 1)));
  q.y0 = static_cast<int>(std::max(std::floor(g.my - g.hy), 0.0f));
  q.y1 = static_cast<int>(std::min(std::ceil(g.my + g.hy), static_cast<float>(H - 1)));
  return q;
}

Binning bin(const std::vector<Gauss>& G, const float* depths, const int32_t* radii, int64_t N, int W, int H,
            int tiles_x, int tiles_y, std::vector<Range>& ranges) {
  const int n_tiles = tiles_x * tiles_y;
  ranges.assign(N, Range{1, 0, 1, 0});
  std::vector<int32_t> live;
  live.reserve(N);
  for (int64_t i = 0; i < N; ++i) {
    const Gauss& g = G[i];
    if (radii[i] <= 0 || !std::isfinite(g.mx) || !std::isfinite(g.my)) continue;
    // Far off-screen means: skip before float->int conversions could overflow.
    if (g.mx + g.hx < 0.0f || g.my + g.hy < 0.0f || g.mx - g.hx > static_cast<float>(W) ||
        g.my - g.hy > static_cast<float>(H))
      continue;
    Range q = pixel_range(g, W, H);
    if (q.x0 > q.x1 || q.y0 > q.y1) continue;
    ranges[i] = q;
    live.push_back(static_cast<int32_t>(i));
  }
  auto key = [&](int32_t i) {
    const float d = depths[i];
    return std::isnan(d) ? std::numeric_limits<float>::infinity() : d;
  };
  std::sort(live.begin(), live.end(), [&](int32_t p, int32_t q) {
    const float dp = key(p), dq = key(q);
    return dp < dq || (dp == dq && p < q);
  });
  Binning b;
  b.offsets.assign(n_tiles + 1, 0);
  for (int32_t i : live) {
    const Range& q = ranges[i];
    for (int ty = q.y0 / TILE; ty <= q.y1 / TILE; ++ty)
      for (int tx = q.x0 / TILE; tx <= q.x1 / TILE; ++tx) b.offsets[ty * tiles_x + tx + 1]++;
  }
  for (int t = 0; t < n_tiles; ++t) b.offsets[t + 1] += b.offsets[t];
  b.ids.resize(b.offsets[n_tiles]);
  std::vector<int32_t> cursor(b.offsets.begin(), b.offsets.end() - 1);
  for (int32_t i : live) {  // depth order is preserved inside every tile list
    const Range& q = ranges[i];
    for (int ty = q.y0 / TILE; ty <= q.y1 / TILE; ++ty)
      for (int tx = q.x0 / TILE; tx <= q.x1 / TILE; ++tx) b.ids[cursor[ty * tiles_x + tx]++] = i;
  }
  return b;
}

std::vector<Gauss> pack(const float* means, const float* conics, const float* colors, const float* opac,
                        const float* depths, const int32_t* radii, int64_t N) {
  std::vector<Gauss> g(N);
  for (int64_t i = 0; i < N; ++i) {
    Gauss& q = g[i];
    q.mx = means[2 * i];
    q.my = means[2 * i + 1];
    q.a = conics[3 * i];
    q.b = conics[3 * i + 1];
    q.c = conics[3 * i + 2];
    q.o = opac[i];
    q.r = static_cast<float>(radii[i]);
    q.cr = colors[3 * i];
    q.cg = colors[3 * i + 1];
    q.cb = colors[3 * i + 2];
    q.z = depths[i];
    const double a = q.a, b = q.b, c = q.c;
    const double thr = 2.0 * std::log(std::max(255.0 * static_cast<double>(q.o), 1.0));
    q.thr = static_cast<float>(thr * (1.0 + 1e-3) + ROW_CULL_MARGIN);
    q.negdet = static_cast<float>(b * b - a * c);
    q.inv_a = a > 0.0 ? static_cast<float>(1.0 / a) : 0.0f;
    q.cull = (a > 0.0 && std::isfinite(q.thr) && std::isfinite(q.negdet) && std::isfinite(q.inv_a) &&
              std::isfinite(q.mx) && std::isfinite(q.b)) ? 1 : 0;
    q.hx = q.r;
    q.hy = q.r;
    if (q.cull && b * b - a * c < 0.0) {
      const double det = a * c - b * b;  // ellipse a dx^2 + 2b dx dy + c dy^2 <= thr: |dx| <= sqrt(thr c / det)
      const double ex = std::sqrt(static_cast<double>(q.thr) * c / det) + ROW_CULL_MARGIN;
      const double ey = std::sqrt(static_cast<double>(q.thr) * a / det) + ROW_CULL_MARGIN;
      if (std::isfinite(ex)) q.hx = std::min(q.hx, static_cast<float>(ex));
      if (std::isfinite(ey)) q.hy = std::min(q.hy, static_cast<float>(ey));
    }
  }
  return g;
}

void check_inputs(const torch::Tensor& means, const torch::Tensor& conics, const torch::Tensor& colors,
                  const torch::Tensor& opac, const torch::Tensor& depths, const torch::Tensor& radii,
                  const torch::Tensor& bg) {
  for (const auto* t : {&means, &conics, &colors, &opac, &depths, &bg}) {
    TORCH_CHECK(t->device().is_cpu(), "rasterize_cpu: inputs must be CPU tensors");
    TORCH_CHECK(t->scalar_type() == torch::kFloat32, "rasterize_cpu: inputs must be float32");
    TORCH_CHECK(t->is_contiguous(), "rasterize_cpu: inputs must be contiguous");
  }
  TORCH_CHECK(radii.scalar_type() == torch::kInt32 && radii.is_contiguous() && radii.device().is_cpu(),
              "rasterize_cpu: radii must be a contiguous CPU int32 tensor");
}

}  // namespace

// Returns (color [3,H,W], depth_sum [H,W], alpha [H,W], T_final [H,W], last [H,W] int32 (number of list entries up to
// and including the last composited Gaussian), tile_offsets [n_tiles+1] int32, tile_ids [pairs] int32).
std::vector<torch::Tensor> forward(torch::Tensor means, torch::Tensor conics, torch::Tensor colors,
                                   torch::Tensor opac, torch::Tensor depths, torch::Tensor radii, torch::Tensor bg,
                                   int64_t W64, int64_t H64, bool poison) {
  check_inputs(means, conics, colors, opac, depths, radii, bg);
  const int W = static_cast<int>(W64), H = static_cast<int>(H64);
  const int64_t N = means.size(0);
  const int tiles_x = (W + TILE - 1) / TILE, tiles_y = (H + TILE - 1) / TILE, n_tiles = tiles_x * tiles_y;
  std::vector<Gauss> G = pack(means.data_ptr<float>(), conics.data_ptr<float>(), colors.data_ptr<float>(),
                              opac.data_ptr<float>(), depths.data_ptr<float>(), radii.data_ptr<int32_t>(), N);
  std::vector<Range> ranges;
  Binning b = bin(G, depths.data_ptr<float>(), radii.data_ptr<int32_t>(), N, W, H, tiles_x, tiles_y, ranges);

  auto fopt = torch::TensorOptions().dtype(torch::kFloat32);
  auto color = torch::empty({3, H, W}, fopt);
  auto dsum = torch::empty({H, W}, fopt);
  auto acc = torch::empty({H, W}, fopt);
  auto tfin = torch::empty({H, W}, fopt);
  auto last = torch::empty({H, W}, torch::TensorOptions().dtype(torch::kInt32));
  if (poison) {  // debug: prove every pixel is written
    for (auto* t : {&color, &dsum, &acc, &tfin}) t->fill_(std::numeric_limits<float>::quiet_NaN());
    last.fill_(-7);
  }
  float* out_c = color.data_ptr<float>();
  float* out_d = dsum.data_ptr<float>();
  float* out_a = acc.data_ptr<float>();
  float* out_t = tfin.data_ptr<float>();
  int32_t* out_l = last.data_ptr<int32_t>();
  const float* bgp = bg.data_ptr<float>();
  const float bg0 = bgp[0], bg1 = bgp[1], bg2 = bgp[2];
  const int32_t* offs = b.offsets.data();
  const int32_t* ids = b.ids.data();
  const Gauss* gs = G.data();
  const int64_t HW = static_cast<int64_t>(H) * W;

#pragma omp parallel for schedule(dynamic, 1) num_threads(at::get_num_threads())
  for (int t = 0; t < n_tiles; ++t) {
    const int tx0 = (t % tiles_x) * TILE, ty0 = (t / tiles_x) * TILE;
    const int rows = std::min(TILE, H - ty0), cols = std::min(TILE, W - tx0);
    // Per-pixel state, one 16-lane vector per tile row.
    v16f T[TILE], C0[TILE], C1[TILE], C2[TILE], D[TILE];
    v16i L[TILE], live[TILE];  // live: -1 while the pixel still composites (0 outside the image / terminated)
    int row_live[TILE];  // 0 once every pixel of the row has terminated (refreshed every CHECK_EVERY Gaussians)
    v16f lane_x;
    v16i in_cols;
    for (int x = 0; x < TILE; ++x) {
      lane_x[x] = static_cast<float>(tx0 + x);
      in_cols[x] = x < cols ? -1 : 0;
    }
    for (int yy = 0; yy < TILE; ++yy) {
      T[yy] = splat(1.0f);
      C0[yy] = C1[yy] = C2[yy] = D[yy] = splat(0.0f);
      L[yy] = splati(0);
      live[yy] = yy < rows ? in_cols : splati(0);
      row_live[yy] = yy < rows ? 1 : 0;
    }
    const float col_lo = static_cast<float>(tx0), col_hi = static_cast<float>(tx0 + cols - 1);
    const int k_beg = offs[t], k_end = offs[t + 1];
    constexpr int CHECK_EVERY = 16;  // how often (in Gaussians) finished rows / tiles are detected
    for (int k = k_beg; k < k_end; ++k) {
      if ((k - k_beg) % CHECK_EVERY == 0 && k > k_beg) {
        int n_rows = 0;
        for (int yy = 0; yy < rows; ++yy) {
          row_live[yy] = any(live[yy]) ? 1 : 0;
          n_rows += row_live[yy];
        }
        if (n_rows == 0) break;
      }
      const int gi = ids[k];
      if (k + PREFETCH < k_end) {
        __builtin_prefetch(&gs[ids[k + PREFETCH]]);
        __builtin_prefetch(&ranges[ids[k + PREFETCH]]);
      }
      const Gauss g = gs[gi];
      const Range& q = ranges[gi];
      const int y_lo = std::max(q.y0, ty0), y_hi = std::min(q.y1, ty0 + rows - 1);
      const v16i slot = splati(k - k_beg + 1);
      const v16f dx = lane_x - g.mx;
      const v16f adx2 = g.a * dx * dx;
      const v16i in_x = (dx <= g.r) & (dx >= -g.r);
      for (int y = y_lo; y <= y_hi; ++y) {
        const int row = y - ty0;
        const float dy = static_cast<float>(y) - g.my;
        if (row_live[row] == 0 || std::fabs(dy) > g.r || !row_may_hit(g, dy, col_lo, col_hi)) continue;
        const v16f power = -0.5f * (adx2 + g.c * dy * dy) - g.b * dx * dy;  // keep in sync with backward
        const v16f oe = g.o * exp_nonpos(power);
        const v16f alpha = sel(oe < ALPHA_MAX, oe, splat(ALPHA_MAX));
        const v16i valid = live[row] & in_x & (power <= 0.0f) & (alpha >= ALPHA_MIN);
        const v16f t_old = T[row];
        const v16f t_new = t_old * (1.0f - alpha);
        const v16i term = valid & (t_new < T_MIN);
        const v16i comp = valid & ~term;
        const v16f w = sel(comp, alpha * t_old, splat(0.0f));
        C0[row] = fmadd(w, splat(g.cr), C0[row]);
        C1[row] = fmadd(w, splat(g.cg), C1[row]);
        C2[row] = fmadd(w, splat(g.cb), C2[row]);
        D[row] = fmadd(w, splat(g.z), D[row]);
        T[row] = sel(comp, t_new, t_old);
        L[row] = seli(comp, slot, L[row]);
        live[row] &= ~term;
      }
    }
    for (int yy = 0; yy < rows; ++yy) {
      for (int xx = 0; xx < cols; ++xx) {
        const int64_t p = static_cast<int64_t>(ty0 + yy) * W + tx0 + xx;
        const float tv = T[yy][xx];
        out_c[p] = C0[yy][xx] + tv * bg0;
        out_c[HW + p] = C1[yy][xx] + tv * bg1;
        out_c[2 * HW + p] = C2[yy][xx] + tv * bg2;
        out_d[p] = D[yy][xx];
        out_a[p] = 1.0f - tv;
        out_t[p] = tv;
        out_l[p] = L[yy][xx];
      }
    }
  }
  auto iopt = torch::TensorOptions().dtype(torch::kInt32);
  auto t_offs = torch::empty({n_tiles + 1}, iopt);
  std::memcpy(t_offs.data_ptr<int32_t>(), b.offsets.data(), sizeof(int32_t) * (n_tiles + 1));
  auto t_ids = torch::empty({static_cast<int64_t>(b.ids.size())}, iopt);
  if (!b.ids.empty()) std::memcpy(t_ids.data_ptr<int32_t>(), b.ids.data(), sizeof(int32_t) * b.ids.size());
  return {color, dsum, acc, tfin, last, t_offs, t_ids};
}

// Returns (grad_means [N,2], grad_conics [N,3], grad_colors [N,3], grad_opacities [N], grad_depths [N]).
std::vector<torch::Tensor> backward(torch::Tensor means, torch::Tensor conics, torch::Tensor colors,
                                    torch::Tensor opac, torch::Tensor depths, torch::Tensor radii, torch::Tensor bg,
                                    int64_t W64, int64_t H64, torch::Tensor t_offs, torch::Tensor t_ids,
                                    torch::Tensor tfin, torch::Tensor last, torch::Tensor g_color,
                                    torch::Tensor g_dsum, torch::Tensor g_alpha, bool poison) {
  check_inputs(means, conics, colors, opac, depths, radii, bg);
  for (const auto* t : {&tfin, &g_color, &g_dsum, &g_alpha}) {
    TORCH_CHECK(t->scalar_type() == torch::kFloat32 && t->is_contiguous(), "rasterize_cpu backward: bad buffer");
  }
  const int W = static_cast<int>(W64), H = static_cast<int>(H64);
  const int64_t N = means.size(0);
  const int tiles_x = (W + TILE - 1) / TILE, tiles_y = (H + TILE - 1) / TILE, n_tiles = tiles_x * tiles_y;
  TORCH_CHECK(t_offs.numel() == n_tiles + 1, "rasterize_cpu backward: tile offsets do not match the image size");
  std::vector<Gauss> G = pack(means.data_ptr<float>(), conics.data_ptr<float>(), colors.data_ptr<float>(),
                              opac.data_ptr<float>(), depths.data_ptr<float>(), radii.data_ptr<int32_t>(), N);
  const int32_t* offs = t_offs.data_ptr<int32_t>();
  const int32_t* ids = t_ids.data_ptr<int32_t>();
  const int64_t n_pairs = t_ids.numel();
  // Same row ranges as the forward binning (only Gaussians present in the tile lists are ever looked up).
  std::vector<Range> ranges(N);
  for (int64_t k = 0; k < n_pairs; ++k) ranges[ids[k]] = pixel_range(G[ids[k]], W, H);
  std::vector<float> rec(static_cast<size_t>(n_pairs) * NG);
  if (poison) std::fill(rec.begin(), rec.end(), std::numeric_limits<float>::quiet_NaN());
  const float* tf = tfin.data_ptr<float>();
  const int32_t* lp = last.data_ptr<int32_t>();
  const float* gc = g_color.data_ptr<float>();
  const float* gd = g_dsum.data_ptr<float>();
  const float* ga = g_alpha.data_ptr<float>();
  const float* bgp = bg.data_ptr<float>();
  const Gauss* gs = G.data();
  float* recp = rec.data();
  const int64_t HW = static_cast<int64_t>(H) * W;

#pragma omp parallel for schedule(dynamic, 1) num_threads(at::get_num_threads())
  for (int t = 0; t < n_tiles; ++t) {
    const int tx0 = (t % tiles_x) * TILE, ty0 = (t / tiles_x) * TILE;
    const int rows = std::min(TILE, H - ty0), cols = std::min(TILE, W - tx0);
    // Per pixel (one vector per tile row): T = transmittance after the current Gaussian (rebuilt back to front),
    // G* = dL/d(outputs), R = sum_{j behind} w_j (G . c_j) + T_final (G_rgb . bg) - dL/dalpha_out T_final, which is
    // all dL/dalpha_i needs: dL/dalpha_i = T_i (G . c_i) - R / (1 - alpha_i)  (c_i = (r, g, b, z), G = (G0..2, GD)).
    v16f T[TILE], R[TILE], G0[TILE], G1[TILE], G2[TILE], GD[TILE];
    v16i L[TILE];
    int row_lmax[TILE];
    v16f lane_x;
    for (int x = 0; x < TILE; ++x) lane_x[x] = static_cast<float>(tx0 + x);
    int kmax = 0;
    for (int yy = 0; yy < TILE; ++yy) {
      row_lmax[yy] = 0;
      for (int xx = 0; xx < TILE; ++xx) {
        const bool in = yy < rows && xx < cols;
        const int64_t p = in ? static_cast<int64_t>(ty0 + yy) * W + tx0 + xx : 0;
        const float tfv = in ? tf[p] : 1.0f;
        const float g0 = in ? gc[p] : 0.0f, g1 = in ? gc[HW + p] : 0.0f, g2 = in ? gc[2 * HW + p] : 0.0f;
        T[yy][xx] = tfv;
        L[yy][xx] = in ? lp[p] : 0;
        G0[yy][xx] = g0;
        G1[yy][xx] = g1;
        G2[yy][xx] = g2;
        GD[yy][xx] = in ? gd[p] : 0.0f;
        R[yy][xx] = tfv * (g0 * bgp[0] + g1 * bgp[1] + g2 * bgp[2]) - (in ? ga[p] : 0.0f) * tfv;
        row_lmax[yy] = std::max(row_lmax[yy], L[yy][xx]);
      }
      kmax = std::max(kmax, row_lmax[yy]);
    }
    const int k0 = offs[t];
    const float col_lo = static_cast<float>(tx0), col_hi = static_cast<float>(tx0 + cols - 1);
    // Records past the last contributor of every pixel are zero (written, not left uninitialised).
    for (int64_t k = k0 + kmax; k < offs[t + 1]; ++k)
      for (int j = 0; j < NG; ++j) recp[k * NG + j] = 0.0f;
    for (int s = kmax; s >= 1; --s) {  // s = slot + 1, back to front
      const int k = k0 + s - 1;
      const int gi = ids[k];
      if (k - PREFETCH >= k0) {
        __builtin_prefetch(&gs[ids[k - PREFETCH]]);
        __builtin_prefetch(&ranges[ids[k - PREFETCH]]);
      }
      const Gauss g = gs[gi];
      const Range& q = ranges[gi];
      const int y_lo = std::max(q.y0, ty0), y_hi = std::min(q.y1, ty0 + rows - 1);
      const v16f dx = lane_x - g.mx;
      const v16f adx2 = g.a * dx * dx;
      const v16i in_x = (dx <= g.r) & (dx >= -g.r);
      const v16i sv = splati(s);
      // Sums over the Gaussian's pixels: colour/depth weights, dL/dopacity, and dL/dpower times dx, dy, dx^2,
      // dx dy, dy^2 (the conic and mean gradients are combinations of these).
      v16f a_r{}, a_g{}, a_bl{}, a_z{}, a_o{}, pdx{}, pdy{}, pdx2{}, pdxdy{}, pdy2{};
      for (int y = y_lo; y <= y_hi; ++y) {
        const int row = y - ty0;
        const float dy = static_cast<float>(y) - g.my;
        if (row_lmax[row] < s || std::fabs(dy) > g.r || !row_may_hit(g, dy, col_lo, col_hi)) continue;
        const v16f power = -0.5f * (adx2 + g.c * dy * dy) - g.b * dx * dy;  // keep in sync with forward
        const v16f e = exp_nonpos(power);
        const v16f oe = g.o * e;
        const v16f alpha = sel(oe < ALPHA_MAX, oe, splat(ALPHA_MAX));
        const v16i valid = (sv <= L[row]) & in_x & (power <= 0.0f) & (alpha >= ALPHA_MIN);
        if (!any(valid)) continue;
        const v16f inv = recip(1.0f - alpha);
        const v16f t_before = T[row] * inv;
        const v16f wv = sel(valid, alpha * t_before, splat(0.0f));
        const v16f g0 = G0[row], g1 = G1[row], g2 = G2[row], gdv = GD[row];
        const v16f gdotc = fmadd(gdv, splat(g.z), fmadd(g2, splat(g.cb), fmadd(g1, splat(g.cg), g0 * g.cr)));
        const v16f dl_da = sel(valid & (oe <= ALPHA_MAX), t_before * gdotc - R[row] * inv, splat(0.0f));
        a_r = fmadd(wv, g0, a_r);
        a_g = fmadd(wv, g1, a_g);
        a_bl = fmadd(wv, g2, a_bl);
        a_z = fmadd(wv, gdv, a_z);
        a_o = fmadd(dl_da, e, a_o);
        const v16f dp = dl_da * alpha;  // dL/dpower (0 where clamped: the clamp passes no gradient)
        const v16f dpx = dp * dx;
        const v16f dpy = dp * dy;
        pdx += dpx;
        pdx2 = fmadd(dpx, dx, pdx2);
        pdy += dpy;
        pdxdy = fmadd(dpx, splat(dy), pdxdy);
        pdy2 = fmadd(dpy, splat(dy), pdy2);
        R[row] = fmadd(wv, gdotc, R[row]);
        T[row] = sel(valid, t_before, T[row]);
      }
      const float s_pdx = hsum(pdx), s_pdy = hsum(pdy);
      float* r = recp + static_cast<int64_t>(k) * NG;
      // power = -0.5 (a dx^2 + c dy^2) - b dx dy, dx = u - mx: d/dmx = a dx + b dy, d/dmy = b dx + c dy.
      r[0] = g.a * s_pdx + g.b * s_pdy;
      r[1] = g.b * s_pdx + g.c * s_pdy;
      r[2] = -0.5f * hsum(pdx2);
      r[3] = -hsum(pdxdy);
      r[4] = -0.5f * hsum(pdy2);
      r[5] = hsum(a_o); r[6] = hsum(a_r); r[7] = hsum(a_g); r[8] = hsum(a_bl); r[9] = hsum(a_z);
    }
  }

  auto fopt = torch::TensorOptions().dtype(torch::kFloat32);
  auto gm = torch::zeros({N, 2}, fopt), gq = torch::zeros({N, 3}, fopt), gcol = torch::zeros({N, 3}, fopt);
  auto go = torch::zeros({N}, fopt), gz = torch::zeros({N}, fopt);
  float* pm = gm.data_ptr<float>(); float* pq = gq.data_ptr<float>(); float* pc = gcol.data_ptr<float>();
  float* po = go.data_ptr<float>(); float* pz = gz.data_ptr<float>();
  // Fixed-order reduction (tile-major pair order): deterministic regardless of thread scheduling. Each thread
  // owns the Gaussians i with i % n_threads == tid and scans all pairs, so no two threads write one Gaussian.
#pragma omp parallel num_threads(at::get_num_threads())
  {
    const int n_thr = omp_get_num_threads(), tid = omp_get_thread_num();
    for (int64_t k = 0; k < n_pairs; ++k) {
      const int64_t i = ids[k];
      if (i % n_thr != tid) continue;
      const float* r = recp + k * NG;
      pm[2 * i] += r[0]; pm[2 * i + 1] += r[1];
      pq[3 * i] += r[2]; pq[3 * i + 1] += r[3]; pq[3 * i + 2] += r[4];
      po[i] += r[5];
      pc[3 * i] += r[6]; pc[3 * i + 1] += r[7]; pc[3 * i + 2] += r[8];
      pz[i] += r[9];
    }
  }
  return {gm, gq, gcol, go, gz};
}

#ifndef DGSLAM_SOURCE_SHA256
#define DGSLAM_SOURCE_SHA256 ""  // the just-in-time build (cpu_kernel.py) checks its own sources
#endif

// The GIL is released while a kernel runs, so a mapping worker thread and the tracking thread render at once.
PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("forward", &forward, "tile-based Gaussian rasterizer forward (CPU, float32)",
        py::call_guard<py::gil_scoped_release>());
  m.def("backward", &backward, "tile-based Gaussian rasterizer backward (CPU, float32)",
        py::call_guard<py::gil_scoped_release>());
  m.attr("source_sha256") = DGSLAM_SOURCE_SHA256;
}
