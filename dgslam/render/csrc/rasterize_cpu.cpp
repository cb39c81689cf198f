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
#include <torch/extension.h>

#include <omp.h>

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
constexpr int NG = 10;  // gradient record per pair: mx, my, a, b, c, o, r, g, b, z

// exp(x) for x <= 0 (Cody-Waite range reduction + Cephes degree-6 polynomial, ~1 ulp), branch-free so loops
// that call it vectorise. Inputs below -87 are clamped (the result is then far below the 1/255 cut-off anyway).
inline float exp_nonpos(float x) {
  x = std::max(x, -87.0f);
  x = std::min(x, 0.0f);
  const float fi = std::floor(x * 1.44269504088896341f + 0.5f);
  float f = x - fi * 0.693359375f;
  f = f + fi * 2.12194440e-4f;
  float y = 1.9875691500e-4f;
  y = y * f + 1.3981999507e-3f;
  y = y * f + 8.3334519073e-3f;
  y = y * f + 4.1665795894e-2f;
  y = y * f + 1.6666665459e-1f;
  y = y * f + 5.0000001201e-1f;
  y = y * (f * f) + f + 1.0f;
  const int32_t bits = (static_cast<int32_t>(fi) + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof(float));
  return y * scale;
}

struct Gauss {  // per-Gaussian data packed for the inner loops
  float mx, my, a, b, c, o, r, cr, cg, cb, z, pad;
};

struct Binning {
  std::vector<int32_t> offsets;  // [n_tiles + 1]
  std::vector<int32_t> ids;      // [pairs], grouped by tile, each tile sorted by (depth, index)
};

struct Range {
  int x0, x1, y0, y1;  // inclusive pixel bounds (conservative superset of the square), empty if x0 > x1
};

inline Range pixel_range(float mx, float my, int r, int W, int H) {
  const float rf = static_cast<float>(r);
  Range q;
  // Same float expressions as the torch backend's binning: floor/ceil make it a superset of |u - mx| <= r.
  q.x0 = static_cast<int>(std::max(std::floor(mx - rf), 0.0f));
  q.x1 = static_cast<int>(std::min(std::ceil(mx + rf), static_cast<float>(W - 1)));
  q.y0 = static_cast<int>(std::max(std::floor(my - rf), 0.0f));
  q.y1 = static_cast<int>(std::min(std::ceil(my + rf), static_cast<float>(H - 1)));
  return q;
}

Binning bin(const float* means, const float* depths, const int32_t* radii, int64_t N, int W, int H, int tiles_x,
            int tiles_y, std::vector<Range>& ranges) {
  const int n_tiles = tiles_x * tiles_y;
  ranges.assign(N, Range{1, 0, 1, 0});
  std::vector<int32_t> live;
  live.reserve(N);
  for (int64_t i = 0; i < N; ++i) {
    const float mx = means[2 * i], my = means[2 * i + 1];
    if (radii[i] <= 0 || !std::isfinite(mx) || !std::isfinite(my)) continue;
    // Far off-screen means: skip before float->int conversions could overflow.
    const float rf = static_cast<float>(radii[i]);
    if (mx + rf < 0.0f || my + rf < 0.0f || mx - rf > static_cast<float>(W) || my - rf > static_cast<float>(H))
      continue;
    Range q = pixel_range(mx, my, radii[i], W, H);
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
    g[i] = Gauss{means[2 * i],      means[2 * i + 1],  conics[3 * i],     conics[3 * i + 1],
                 conics[3 * i + 2], opac[i],           static_cast<float>(radii[i]), colors[3 * i],
                 colors[3 * i + 1], colors[3 * i + 2], depths[i],         0.0f};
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
  std::vector<Range> ranges;
  Binning b = bin(means.data_ptr<float>(), depths.data_ptr<float>(), radii.data_ptr<int32_t>(), N, W, H, tiles_x,
                  tiles_y, ranges);
  std::vector<Gauss> G = pack(means.data_ptr<float>(), conics.data_ptr<float>(), colors.data_ptr<float>(),
                              opac.data_ptr<float>(), depths.data_ptr<float>(), radii.data_ptr<int32_t>(), N);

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
    alignas(64) float T[TPIX], C0[TPIX], C1[TPIX], C2[TPIX], D[TPIX];
    alignas(64) int32_t L[TPIX], done[TPIX];
    alignas(64) float lane_x[TILE];
    for (int i = 0; i < TPIX; ++i) {
      T[i] = 1.0f; C0[i] = C1[i] = C2[i] = D[i] = 0.0f; L[i] = 0;
      // Lanes outside the image count as already finished.
      done[i] = ((i % TILE) < cols && (i / TILE) < rows) ? 0 : 1;
    }
    for (int x = 0; x < TILE; ++x) lane_x[x] = static_cast<float>(tx0 + x);
    int n_live = rows * cols;
    const int k_end = offs[t + 1];
    for (int k = offs[t]; k < k_end && n_live > 0; ++k) {
      const int gi = ids[k];
      const Gauss g = gs[gi];
      const Range& q = ranges[gi];
      const int y_lo = std::max(q.y0, ty0), y_hi = std::min(q.y1, ty0 + rows - 1);
      const int slot = k - offs[t] + 1;
      int n_term = 0;
      for (int y = y_lo; y <= y_hi; ++y) {
        const float dy = static_cast<float>(y) - g.my;
        if (std::fabs(dy) > g.r) continue;
        const int row = (y - ty0) * TILE;
        float* Tr = T + row; float* c0 = C0 + row; float* c1 = C1 + row; float* c2 = C2 + row;
        float* dr = D + row; int32_t* lr = L + row; int32_t* dn = done + row;
#pragma omp simd reduction(+ : n_term)
        for (int x = 0; x < TILE; ++x) {
          const float dx = lane_x[x] - g.mx;
          const float power = -0.5f * (g.a * dx * dx + g.c * dy * dy) - g.b * dx * dy;
          const float alpha = std::min(ALPHA_MAX, g.o * exp_nonpos(power));
          const bool valid = (dn[x] == 0) & (std::fabs(dx) <= g.r) & (power <= 0.0f) & (alpha >= ALPHA_MIN);
          const float t_old = Tr[x];
          const float t_new = t_old * (1.0f - alpha);
          const bool term = valid & (t_new < T_MIN);
          const bool comp = valid & !term;
          const float w = comp ? alpha * t_old : 0.0f;
          c0[x] += w * g.cr;
          c1[x] += w * g.cg;
          c2[x] += w * g.cb;
          dr[x] += w * g.z;
          Tr[x] = comp ? t_new : t_old;
          lr[x] = comp ? slot : lr[x];
          dn[x] = term ? 1 : dn[x];
          n_term += term ? 1 : 0;
        }
      }
      n_live -= n_term;
    }
    for (int yy = 0; yy < rows; ++yy) {
      for (int xx = 0; xx < cols; ++xx) {
        const int i = yy * TILE + xx;
        const int64_t p = static_cast<int64_t>(ty0 + yy) * W + tx0 + xx;
        out_c[p] = C0[i] + T[i] * bg0;
        out_c[HW + p] = C1[i] + T[i] * bg1;
        out_c[2 * HW + p] = C2[i] + T[i] * bg2;
        out_d[p] = D[i];
        out_a[p] = 1.0f - T[i];
        out_t[p] = T[i];
        out_l[p] = L[i];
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
    alignas(64) float T[TPIX], S0[TPIX], S1[TPIX], S2[TPIX], SD[TPIX], TF[TPIX];
    alignas(64) float G0[TPIX], G1[TPIX], G2[TPIX], GD[TPIX], GA[TPIX];
    alignas(64) int32_t L[TPIX];
    alignas(64) float lane_x[TILE];
    int kmax = 0;
    for (int i = 0; i < TPIX; ++i) {
      const int yy = i / TILE, xx = i % TILE;
      const bool in = yy < rows && xx < cols;
      const int64_t p = in ? static_cast<int64_t>(ty0 + yy) * W + tx0 + xx : 0;
      const float tfv = in ? tf[p] : 1.0f;
      T[i] = tfv;
      TF[i] = tfv;
      L[i] = in ? lp[p] : 0;
      G0[i] = in ? gc[p] : 0.0f;
      G1[i] = in ? gc[HW + p] : 0.0f;
      G2[i] = in ? gc[2 * HW + p] : 0.0f;
      GD[i] = in ? gd[p] : 0.0f;
      GA[i] = in ? ga[p] : 0.0f;
      // Suffix sums of what lies behind the current Gaussian (the background term included for colour).
      S0[i] = tfv * bgp[0];
      S1[i] = tfv * bgp[1];
      S2[i] = tfv * bgp[2];
      SD[i] = 0.0f;
      kmax = std::max(kmax, L[i]);
    }
    for (int x = 0; x < TILE; ++x) lane_x[x] = static_cast<float>(tx0 + x);
    const int k0 = offs[t];
    // Records past the last contributor of every pixel are zero (written, not left uninitialised).
    for (int64_t k = k0 + kmax; k < offs[t + 1]; ++k)
      for (int j = 0; j < NG; ++j) recp[k * NG + j] = 0.0f;
    for (int s = kmax; s >= 1; --s) {  // s = slot + 1, back to front
      const int k = k0 + s - 1;
      const int gi = ids[k];
      const Gauss g = gs[gi];
      const float rf = g.r;
      const int y_lo = std::max(static_cast<int>(std::max(std::floor(g.my - rf), 0.0f)), ty0);
      const int y_hi = std::min(static_cast<int>(std::min(std::ceil(g.my + rf), static_cast<float>(H - 1))),
                                ty0 + rows - 1);
      float a_mx = 0, a_my = 0, a_a = 0, a_b = 0, a_c = 0, a_o = 0, a_r = 0, a_g = 0, a_bl = 0, a_z = 0;
      for (int y = y_lo; y <= y_hi; ++y) {
        const float dy = static_cast<float>(y) - g.my;
        if (std::fabs(dy) > rf) continue;
        const int row = (y - ty0) * TILE;
#pragma omp simd reduction(+ : a_mx, a_my, a_a, a_b, a_c, a_o, a_r, a_g, a_bl, a_z)
        for (int x = 0; x < TILE; ++x) {
          const int i = row + x;
          const float dx = lane_x[x] - g.mx;
          const float power = -0.5f * (g.a * dx * dx + g.c * dy * dy) - g.b * dx * dy;
          const float e = exp_nonpos(power);
          const float og = g.o * e;
          const float alpha = std::min(ALPHA_MAX, og);
          const bool valid = (s <= L[i]) & (std::fabs(dx) <= rf) & (power <= 0.0f) & (alpha >= ALPHA_MIN);
          const float one_m = 1.0f - alpha;
          const float inv = 1.0f / one_m;
          const float t_before = T[i] * inv;
          const float w = alpha * t_before;
          const float g0 = G0[i], g1 = G1[i], g2 = G2[i], gdv = GD[i];
          float dl_da = g0 * (g.cr * t_before - S0[i] * inv) + g1 * (g.cg * t_before - S1[i] * inv) +
                        g2 * (g.cb * t_before - S2[i] * inv) + gdv * (g.z * t_before - SD[i] * inv) +
                        GA[i] * TF[i] * inv;
          dl_da = valid ? dl_da : 0.0f;
          const float wv = valid ? w : 0.0f;
          a_r += wv * g0;
          a_g += wv * g1;
          a_bl += wv * g2;
          a_z += wv * gdv;
          const bool unclamped = og <= ALPHA_MAX;
          const float dl_dpow = unclamped ? dl_da * alpha : 0.0f;
          a_o += unclamped ? dl_da * e : 0.0f;
          a_a += -0.5f * dl_dpow * dx * dx;
          a_b += -dl_dpow * dx * dy;
          a_c += -0.5f * dl_dpow * dy * dy;
          a_mx += dl_dpow * (g.a * dx + g.b * dy);
          a_my += dl_dpow * (g.b * dx + g.c * dy);
          S0[i] += wv * g.cr;
          S1[i] += wv * g.cg;
          S2[i] += wv * g.cb;
          SD[i] += wv * g.z;
          T[i] = valid ? t_before : T[i];
        }
      }
      float* r = recp + static_cast<int64_t>(k) * NG;
      r[0] = a_mx; r[1] = a_my; r[2] = a_a; r[3] = a_b; r[4] = a_c;
      r[5] = a_o; r[6] = a_r; r[7] = a_g; r[8] = a_bl; r[9] = a_z;
    }
  }

  auto fopt = torch::TensorOptions().dtype(torch::kFloat32);
  auto gm = torch::zeros({N, 2}, fopt), gq = torch::zeros({N, 3}, fopt), gcol = torch::zeros({N, 3}, fopt);
  auto go = torch::zeros({N}, fopt), gz = torch::zeros({N}, fopt);
  float* pm = gm.data_ptr<float>(); float* pq = gq.data_ptr<float>(); float* pc = gcol.data_ptr<float>();
  float* po = go.data_ptr<float>(); float* pz = gz.data_ptr<float>();
  // Fixed-order reduction (tile-major pair order): deterministic regardless of thread scheduling.
  for (int64_t k = 0; k < n_pairs; ++k) {
    const int64_t i = ids[k];
    const float* r = recp + k * NG;
    pm[2 * i] += r[0]; pm[2 * i + 1] += r[1];
    pq[3 * i] += r[2]; pq[3 * i + 1] += r[3]; pq[3 * i + 2] += r[4];
    po[i] += r[5];
    pc[3 * i] += r[6]; pc[3 * i + 1] += r[7]; pc[3 * i + 2] += r[8];
    pz[i] += r[9];
  }
  return {gm, gq, gcol, go, gz};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("forward", &forward, "tile-based Gaussian rasterizer forward (CPU, float32)");
  m.def("backward", &backward, "tile-based Gaussian rasterizer backward (CPU, float32)");
}
