/* Perception's inner loops in C: the RANSAC scores and plane refinement (plane.py), the
 * colour test and the candidates' points (segment.py, pipeline.py), the connected components
 * (segment.py), the box filters and closed-form eigenvectors of the normals (cloud.py), the
 * convex hull of the box fit (features.py) and the pair features and histograms of the VFH
 * (vfh.py).
 *
 * Built and loaded by keyframe_lfd/perception/_kernel.py (no library but libm). Each function
 * does the arithmetic of the numpy stage it replaces, operation for operation in the same order
 * (compiled without fused multiply-adds or fast-math: +, -, *, / and sqrt are correctly rounded,
 * so the floats are the same); the transcendental functions and powers (arccos, cos, arctan2,
 * x**3) stay in numpy, whose SIMD versions need not round as libm does. Work arrays come from
 * the caller; nothing is kept between calls (reentrant).
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

/* Loops that vectorise get a build per instruction set, chosen when the library is loaded (the
 * same floats: element-wise IEEE arithmetic in the same order, in wider registers; -DKP_NO_CLONES
 * builds the baseline alone, which the tests compare with). */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__) && \
    !defined(KP_NO_CLONES)
#define KP_SIMD __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define KP_SIMD
#endif

int kp_abi(void) { return 1; }

/* ------------------------------------------------------------------------------------------
 * Table plane (plane._count_inliers, plane._polish, plane._refine)
 * ---------------------------------------------------------------------------------------- */

/* For each hypothesis k (nrm: (n_hyp, 3), off: (n_hyp,)) the points within thr of it,
 * |nrm0 x + nrm2 z + nrm1 y + off| < thr added in that order; returns the first hypothesis
 * with the most. */
KP_SIMD
int64_t kp_ransac_best(const double* restrict x, const double* restrict y,
                       const double* restrict z, int64_t n, const double* restrict nrm,
                       const double* restrict off, int64_t n_hyp, double thr,
                       int64_t* restrict counts) {
  int64_t best = 0;
  for (int64_t k = 0; k < n_hyp; k++) {
    const double a = nrm[3 * k], b = nrm[3 * k + 1], c = nrm[3 * k + 2], d = off[k];
    int64_t count = 0;
    for (int64_t i = 0; i < n; i++) {
      double r = a * x[i];
      r += c * z[i];
      r += b * y[i];
      r += d;
      count += fabs(r) < thr;
    }
    counts[k] = count;
    if (count > counts[best]) best = k;
  }
  return best;
}

/* The points within thr of n . p + d = 0 (x n0 + y n1 + z n2 + d, in that order) as bytes 0/1;
 * returns their count. */
KP_SIMD
int64_t kp_plane_near(const double* restrict x, const double* restrict y,
                      const double* restrict z, int64_t n, const double* restrict nv, double d,
                      double thr, uint8_t* restrict near) {
  const double n0 = nv[0], n1 = nv[1], n2 = nv[2];
  int64_t count = 0;
  for (int64_t i = 0; i < n; i++) {
    double r = x[i] * n0;
    r += y[i] * n1;
    r += z[i] * n2;
    r += d;
    const int in = fabs(r) < thr;
    near[i] = (uint8_t)in;
    count += in;
  }
  return count;
}

/* The mean of the points where keep (each coordinate's sum added row after row from the first
 * row, then divided by the count: mean(axis=0)'s numbers) and their scatter's six sums
 * q0q0, q0q1, q0q2, q1q1, q1q2, q2q2 (q = p - mean, each added row after row from a zero);
 * returns the count. */
int64_t kp_plane_moments(const double* x, const double* y, const double* z, int64_t n,
                         const uint8_t* keep, double* centre, double* sums) {
  int64_t m = 0;
  double s0 = 0.0, s1 = 0.0, s2 = 0.0;
  for (int64_t i = 0; i < n; i++) {
    if (!keep[i]) continue;
    if (m == 0) {
      s0 = x[i];
      s1 = y[i];
      s2 = z[i];
    } else {
      s0 += x[i];
      s1 += y[i];
      s2 += z[i];
    }
    m++;
  }
  const double c0 = s0 / (double)m, c1 = s1 / (double)m, c2 = s2 / (double)m;
  centre[0] = c0;
  centre[1] = c1;
  centre[2] = c2;
  double t[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
  for (int64_t i = 0; i < n; i++) {
    if (!keep[i]) continue;
    const double q0 = x[i] - c0, q1 = y[i] - c1, q2 = z[i] - c2;
    t[0] += q0 * q0;
    t[1] += q0 * q1;
    t[2] += q0 * q2;
    t[3] += q1 * q1;
    t[4] += q1 * q2;
    t[5] += q2 * q2;
  }
  memcpy(sums, t, sizeof t);
  return m;
}

/* ------------------------------------------------------------------------------------------
 * Colour candidates (segment._saturated, segment.colour_table, pipeline._candidates)
 * ---------------------------------------------------------------------------------------- */

/* pass[i] = 1 where pixel i of an (n, 3) uint8 image passes the saturation and value tests as
 * segment._saturated makes them, in float32: float(max) >= val and float(max - min) >= sat *
 * float(max) (and where[i], if where is given). */
KP_SIMD
void kp_saturated(const uint8_t* restrict rgb, int64_t n, const uint8_t* restrict where,
                  float val, float sat, uint8_t* restrict pass) {
  for (int64_t i = 0; i < n; i++) {
    const uint8_t r = rgb[3 * i], g = rgb[3 * i + 1], b = rgb[3 * i + 2];
    const uint8_t mx = r > g ? (r > b ? r : b) : (g > b ? g : b);
    const uint8_t mn = r < g ? (r < b ? r : b) : (g < b ? g : b);
    const float fmx = (float)mx;
    pass[i] = (uint8_t)((fmx >= val) & ((float)(uint8_t)(mx - mn) >= sat * fmx));
  }
  if (where)
    for (int64_t i = 0; i < n; i++) pass[i] &= where[i];
}

/* The pixels that passed (pass: kp_saturated's), as increasing flat indices, each with the
 * row (key) of its colour in the increasing table of their distinct 24-bit codes
 * r << 16 | g << 8 | b (codes: up to max_codes). Returns the number of pixels; *n_codes is the
 * number of distinct codes, or -1 if more than max_codes (then key is undefined). */
int64_t kp_colour_keys(const uint8_t* restrict rgb, const uint8_t* restrict pass, int64_t n,
                       int64_t* restrict flat, int64_t* restrict key, int32_t* restrict codes,
                       int64_t max_codes, int64_t* restrict n_codes) {
  int64_t m = 0, u = 0, last = -1;
  int32_t last_code = -1;
  for (int64_t i = 0; i < n; i++) {
    if (!pass[i]) continue;
    const int32_t code =
        (int32_t)rgb[3 * i] << 16 | (int32_t)rgb[3 * i + 1] << 8 | (int32_t)rgb[3 * i + 2];
    if (code != last_code && u >= 0) { /* a colour's row in the table so far (first seen) */
      int64_t j = 0;
      while (j < u && codes[j] != code) j++;
      if (j == u) {
        if (u < max_codes)
          codes[u++] = code;
        else
          u = -1;
      }
      last = j;
      last_code = code;
    }
    flat[m] = i;
    key[m] = last;
    m++;
  }
  *n_codes = u;
  if (u < 0) return m;
  /* the table in increasing order, and each pixel's row in it */
  int64_t rank[max_codes > 0 ? max_codes : 1], order[max_codes > 0 ? max_codes : 1];
  for (int64_t j = 0; j < u; j++) order[j] = j;
  for (int64_t j = 1; j < u; j++) {
    const int64_t o = order[j];
    int64_t k = j;
    for (; k > 0 && codes[order[k - 1]] > codes[o]; k--) order[k] = order[k - 1];
    order[k] = o;
  }
  int32_t sorted[max_codes > 0 ? max_codes : 1];
  for (int64_t j = 0; j < u; j++) {
    rank[order[j]] = j;
    sorted[j] = codes[order[j]];
  }
  memcpy(codes, sorted, (size_t)u * sizeof(int32_t));
  for (int64_t i = 0; i < m; i++) key[i] = rank[key[i]];
  return m;
}

/* pipeline._candidates's points: of the m pixels flat (their colour keys key), the robot-frame
 * points rays[:, p] * depth[p] + t (rays: (3, npix); depth float32 if f32 else float64), kept
 * where n . p + off > tol (x n0, + y n1, + z n2, + off, in that order); the kept ones' flat
 * indices, keys and coordinates are written in order. Returns their count. */
int64_t kp_candidates(const int64_t* restrict flat, const int64_t* restrict key, int64_t m,
                      const void* restrict depth, int f32, const double* restrict rays,
                      int64_t npix, const double* restrict t, const double* restrict nv,
                      double off, double tol, int64_t* restrict flat_out,
                      int64_t* restrict key_out, double* restrict x, double* restrict y,
                      double* restrict z) {
  const float* d32 = (const float*)depth;
  const double* d64 = (const double*)depth;
  int64_t k = 0;
  for (int64_t i = 0; i < m; i++) {
    const int64_t p = flat[i];
    const double zd = f32 ? (double)d32[p] : d64[p];
    const double px = rays[p] * zd + t[0];
    const double py = rays[npix + p] * zd + t[1];
    const double pz = rays[2 * npix + p] * zd + t[2];
    double dist = px * nv[0];
    dist += py * nv[1];
    dist += pz * nv[2];
    dist += off;
    flat_out[k] = p;
    key_out[k] = key[i];
    x[k] = px;
    y[k] = py;
    z[k] = pz;
    k += dist > tol;
  }
  return k;
}

/* ------------------------------------------------------------------------------------------
 * Connected components (segment.grid_components)
 * ---------------------------------------------------------------------------------------- */

static int64_t root_of(int64_t* parent, int64_t i) {
  int64_t r = i;
  while (parent[r] != r) r = parent[r];
  while (parent[i] != r) {
    int64_t next = parent[i];
    parent[i] = r;
    i = next;
  }
  return r;
}

static void join(int64_t* parent, int64_t a, int64_t b) {
  a = root_of(parent, a);
  b = root_of(parent, b);
  if (a < b)
    parent[b] = a;
  else if (b < a)
    parent[a] = b;
}

/* Squared distance as _arith.dot3 of the difference: ((d0 d0 + d2 d2) + d1 d1) + 0.0. */
static double dist2(const double* x, const double* y, const double* z, int64_t i, int64_t j) {
  const double d0 = x[i] - x[j], d1 = y[i] - y[j], d2 = z[i] - z[j];
  return ((d0 * d0 + d2 * d2) + d1 * d1) + 0.0;
}

/* Components of m candidate pixels (flat: increasing row-major indices into an image `width`
 * wide; their points by coordinates x, y, z): 4-neighbours less than sqrt(d2) apart are linked.
 * labels: the component of each, numbered by its first candidate. index: work of
 * (h + 1) * w int64, the candidates' bounding box (h rows from flat[0]'s, w columns from
 * c0) and a row of padding. Returns the number of components. */
int64_t kp_components(const int64_t* flat, int64_t m, int64_t width, const double* x,
                      const double* y, const double* z, double d2, int64_t r0, int64_t c0,
                      int64_t h, int64_t w, int64_t* index, int64_t* labels) {
  if (m == 0) return 0;
  int64_t* parent = labels;
  for (int64_t k = 0; k < (h + 1) * w; k++) index[k] = -1;
  for (int64_t i = 0; i < m; i++) {
    const int64_t row = flat[i] / width, col = flat[i] % width;
    index[(row - r0) * w + (col - c0)] = i;
    parent[i] = i;
  }
  for (int64_t i = 0; i < m; i++) {
    const int64_t row = flat[i] / width, col = flat[i] % width;
    if (i + 1 < m && flat[i + 1] - flat[i] == 1 && col + 1 < width &&
        dist2(x, y, z, i, i + 1) < d2)
      join(parent, i, i + 1);
    const int64_t j = index[(row - r0 + 1) * w + (col - c0)];
    if (j >= 0 && dist2(x, y, z, i, j) < d2) join(parent, i, j);
  }
  /* every candidate to its root (a parent is never after its child: the roots are the
   * components' first candidates), then the roots numbered in order */
  for (int64_t i = 0; i < m; i++) parent[i] = parent[parent[i]];
  int64_t n = 0;
  for (int64_t i = 0; i < m; i++) labels[i] = parent[i] == i ? n++ : labels[parent[i]];
  return n;
}

/* ------------------------------------------------------------------------------------------
 * Normals (cloud._normals, cloud._smallest_eigenvalue, cloud._smallest_eigenvector_sym)
 * ---------------------------------------------------------------------------------------- */

/* The bounding box of the pixels of increasing flat indices in an image `width` wide:
 * box = [first row, first column, rows, columns]. */
void kp_crop(const int64_t* flat, int64_t n, int64_t width, int64_t* box) {
  int64_t cmin = flat[0] % width, cmax = cmin;
  for (int64_t i = 1; i < n; i++) {
    const int64_t c = flat[i] % width;
    if (c < cmin) cmin = c;
    if (c > cmax) cmax = c;
  }
  box[0] = flat[0] / width;
  box[1] = cmin;
  box[2] = flat[n - 1] / width - box[0] + 1;
  box[3] = cmax - cmin + 1;
}

#define NCH 10

/* The rows and columns of n pixels of increasing flat indices in an image `width` wide, relative
 * to the bounding box `box` (kp_crop's), and where each of its h rows starts among them:
 * start (h + 1). No division per pixel: the rows only increase. */
static void rows_of(const int64_t* flat, int64_t n, int64_t width, const int64_t* box,
                    int32_t* rc, int64_t* start) {
  const int64_t r0 = box[0], c0 = box[1], h = box[2];
  int64_t row = 0, row_end = (r0 + 1) * width; /* the present row and its end */
  start[0] = 0;
  for (int64_t i = 0; i < n; i++) {
    if (flat[i] >= row_end) {
      const int64_t next = flat[i] / width - r0;
      while (row < next) start[++row] = i;
      row_end = (r0 + row + 1) * width;
    }
    rc[2 * i] = (int32_t)row;
    rc[2 * i + 1] = (int32_t)(flat[i] - (r0 + row) * width - c0);
  }
  while (row < h) start[++row] = n;
}

/* The loops over pixels below take each array as its own restrict parameter: so they
 * vectorise. */

/* The covariances a00, a11, a22, a01, a02, a12 of the window means m0..m9 (channels 1, q0, q1,
 * q2, q0q0, q0q1, q0q2, q1q1, q1q2, q2q2): second moments less the mean's outer product, the
 * moments divided by m0 where the window holds 3 or more pixels (m0 k^2 > 2.5), else by 1. */
KP_SIMD __attribute__((noinline)) static void covariances(
    int64_t n, double kk, const double* restrict m0, const double* restrict m1,
    const double* restrict m2, const double* restrict m3, const double* restrict m4,
    const double* restrict m5, const double* restrict m6, const double* restrict m7,
    const double* restrict m8, const double* restrict m9, double* restrict a00,
    double* restrict a11, double* restrict a22, double* restrict a01, double* restrict a02,
    double* restrict a12) {
  for (int64_t i = 0; i < n; i++) {
    const double safe = m0[i] * kk > 2.5 ? m0[i] : 1.0;
    const double mx = m1[i] / safe, my = m2[i] / safe, mz = m3[i] / safe;
    a00[i] = m4[i] / safe - mx * mx;
    a11[i] = m7[i] / safe - my * my;
    a22[i] = m9[i] / safe - mz * mz;
    a01[i] = m5[i] / safe - mx * my;
    a02[i] = m6[i] / safe - mx * mz;
    a12[i] = m8[i] / safe - my * mz;
  }
}

/* What cloud._smallest_eigenvalue computes before its arccos: q, p, safe_p, det. */
KP_SIMD __attribute__((noinline)) static void eigen_inputs(
    int64_t n, const double* restrict a00, const double* restrict a11,
    const double* restrict a22, const double* restrict a01, const double* restrict a02,
    const double* restrict a12, double* restrict q_out, double* restrict p_out,
    double* restrict safe_out, double* restrict det_out) {
  for (int64_t i = 0; i < n; i++) {
    const double q = ((a00[i] + a11[i]) + a22[i]) / 3.0;
    const double b00 = a00[i] - q, b11 = a11[i] - q, b22 = a22[i] - q;
    const double c01 = a01[i], c02 = a02[i], c12 = a12[i];
    const double p = sqrt((((b00 * b00 + b11 * b11) + b22 * b22) +
                           2.0 * ((c01 * c01 + c02 * c02) + c12 * c12)) /
                          6.0);
    q_out[i] = q;
    p_out[i] = p;
    safe_out[i] = p > 0.0 ? p : 1.0;
    det_out[i] = (b00 * (b11 * b22 - c12 * c12) - c01 * (c01 * b22 - c12 * c02)) +
                 c02 * (c01 * c12 - b11 * c02);
  }
}

/* cloud._smallest_eigenvector_sym: the largest cross product of two rows of a - lam I (the
 * first largest, the first NaN), divided by its length (NaN where that is 0 or NaN). */
KP_SIMD __attribute__((noinline)) static void eigenvectors(
    int64_t n, const double* restrict a00, const double* restrict a11,
    const double* restrict a22, const double* restrict a01, const double* restrict a02,
    const double* restrict a12, const double* restrict lam, double* restrict o0,
    double* restrict o1, double* restrict o2) {
  for (int64_t i = 0; i < n; i++) {
    const double l = lam[i], zero = l * 0.0;
    const double m00 = a00[i] - l, m11 = a11[i] - l, m22 = a22[i] - l;
    const double m01 = a01[i] - zero, m02 = a02[i] - zero, m12 = a12[i] - zero;
    /* rows (m00 m01 m02), (m01 m11 m12), (m02 m12 m22): their cross products 01, 02, 12 */
    const double x0 = m01 * m12 - m02 * m11, x1 = m02 * m01 - m00 * m12;
    const double x2 = m00 * m11 - m01 * m01;
    const double y0 = m01 * m22 - m02 * m12, y1 = m02 * m02 - m00 * m22;
    const double y2 = m00 * m12 - m01 * m02;
    const double z0 = m11 * m22 - m12 * m12, z1 = m12 * m02 - m01 * m22;
    const double z2 = m01 * m12 - m11 * m02;
    const double nx = ((x0 * x0 + x2 * x2) + x1 * x1) + 0.0;
    const double ny = ((y0 * y0 + y2 * y2) + y1 * y1) + 0.0;
    const double nz = ((z0 * z0 + z2 * z2) + z1 * z1) + 0.0;
    const int take_y = !(ny <= nx) && nx == nx;
    double top = take_y ? ny : nx;
    double v0 = take_y ? y0 : x0, v1 = take_y ? y1 : x1, v2 = take_y ? y2 : x2;
    const int take_z = !(nz <= top) && top == top;
    top = take_z ? nz : top;
    v0 = take_z ? z0 : v0;
    v1 = take_z ? z1 : v1;
    v2 = take_z ? z2 : v2;
    const double length = sqrt(top);
    const double inv = length > 0.0 ? length : NAN;
    o0[i] = v0 / inv;
    o1[i] = v1 / inv;
    o2[i] = v2 / inv;
  }
}

/* The normals' window sums and what the closed-form eigenvalue needs, per pixel.
 *
 * The channels 1, q0, q1, q2, q0q0, q0q1, q0q2, q1q1, q1q2, q2q2 (q = point - centre) of the
 * pixels in their bounding box (box: kp_crop's; zero elsewhere) are box-filtered with a
 * (2 radius + 1) window as scipy.ndimage.uniform_filter(mode="constant") does: along the
 * columns, then along the rows, each line's running sum started from a zero over the window
 * about its first element (zeros beyond the ends), then `sum += entering - leaving`, each output
 * the sum divided by the window's length. A running sum that starts from +0.0 is never -0.0
 * (round to nearest), so adding a zero leaves it as it is: the additions of zeros are skipped
 * where that saves work.
 *
 * Outputs (each of n entries, in the pixels' order): cov (6, n) the covariance entries a00,
 * a11, a22, a01, a02, a12 (the identity where fewer than 3 neighbours), eig (4, n) q, p,
 * safe_p, det of _smallest_eigenvalue, ok (n) whether 3 or more neighbours. Work: `iwork`
 * n + rows + 1 int64, `work` (2 n + 3 cols + 2 radius + 1) * 10 doubles. */
KP_SIMD
void kp_normals_moments(const double* restrict pts, const int64_t* restrict flat, int64_t n,
                        int64_t width, const double* restrict centre, int64_t radius,
                        const int64_t* restrict box, int64_t* restrict iwork,
                        double* restrict work, double* restrict cov, double* restrict eig,
                        uint8_t* restrict ok) {
  const int64_t h = box[2], w = box[3], r = radius;
  const double kd = (double)(2 * r + 1), kk = kd * kd;
  int32_t* restrict rc = (int32_t*)iwork;  /* (n, 2) row and column in the box */
  int64_t* restrict start = iwork + n;     /* (h + 1) where each row's pixels start */
  double* restrict chan = work;            /* (n, NCH) */
  double* restrict win = chan + n * NCH;   /* (NCH, n) the window means at the pixels */
  double* restrict acc = win + n * NCH;    /* (w, NCH) the columns' running sums */
  double* restrict diff = acc + w * NCH;   /* (w, NCH) what enters less what leaves */
  double* restrict colsum = diff + w * NCH; /* (w + 2 r + 1, NCH): r + 1 zeros, the outputs */
  rows_of(flat, n, width, box, rc, start);
  for (int64_t i = 0; i < n; i++) {
    const double q0 = pts[3 * i] - centre[0], q1 = pts[3 * i + 1] - centre[1],
                 q2 = pts[3 * i + 2] - centre[2];
    double* c = chan + i * NCH;
    c[0] = 1.0;
    c[1] = q0;
    c[2] = q1;
    c[3] = q2;
    c[4] = q0 * q0;
    c[5] = q0 * q1;
    c[6] = q0 * q2;
    c[7] = q1 * q1;
    c[8] = q1 * q2;
    c[9] = q2 * q2;
  }
  memset(acc, 0, (size_t)(w * NCH) * sizeof(double));
  memset(colsum, 0, (size_t)((w + 2 * r + 1) * NCH) * sizeof(double));
  double* restrict col = colsum + (r + 1) * NCH; /* zeros for columns -r - 1 .. -1, w .. w + r */
  /* the columns' sums over the window about row 0: rows 0..r, in order */
  for (int64_t i = 0; i < start[r + 1 < h ? r + 1 : h]; i++) {
    double* a = acc + rc[2 * i + 1] * NCH;
    for (int ch = 0; ch < NCH; ch++) a[ch] += chan[i * NCH + ch];
  }
  for (int64_t p = 0; p < w * NCH; p++) col[p] = acc[p] / kd;
  for (int64_t row = 0; row < h; row++) {
    const int64_t enter = row + r, leave = row - r - 1;
    const int64_t e0 = enter < h ? start[enter] : 0, e1 = enter < h ? start[enter + 1] : 0;
    const int64_t g0 = leave >= 0 ? start[leave] : 0, g1 = leave >= 0 ? start[leave + 1] : 0;
    if (row > 0 && (e0 < e1 || g0 < g1)) { /* the pixels of row + r enter, row - r - 1 leave */
      memset(diff, 0, (size_t)(w * NCH) * sizeof(double));
      for (int64_t i = e0; i < e1; i++)
        memcpy(diff + rc[2 * i + 1] * NCH, chan + i * NCH, NCH * sizeof(double));
      for (int64_t i = g0; i < g1; i++) {
        double* d = diff + rc[2 * i + 1] * NCH;
        for (int ch = 0; ch < NCH; ch++) d[ch] = d[ch] - chan[i * NCH + ch];
      }
      for (int64_t p = 0; p < w * NCH; p++) {
        acc[p] += diff[p];
        col[p] = acc[p] / kd;
      }
    }
    if (start[row] == start[row + 1]) continue; /* no pixel wanted in this row */
    /* along the row: the running sums of the column outputs, read at the row's pixels */
    double s[NCH];
    for (int ch = 0; ch < NCH; ch++) s[ch] = 0.0;
    for (int64_t t = -r; t <= r; t++)
      for (int ch = 0; ch < NCH; ch++) s[ch] += col[t * NCH + ch];
    int64_t c = 0;
    for (int64_t i = start[row]; i < start[row + 1]; i++) {
      for (const int64_t ci = rc[2 * i + 1]; c < ci; c++) {
        const double* in = col + (c + 1 + r) * NCH;
        const double* gone = col + (c - r) * NCH;
        for (int ch = 0; ch < NCH; ch++) s[ch] += in[ch] - gone[ch];
      }
      for (int ch = 0; ch < NCH; ch++) win[ch * n + i] = s[ch]; /* divided below */
    }
  }
  for (int64_t p = 0; p < n * NCH; p++) win[p] = win[p] / kd;
  covariances(n, kk, win, win + n, win + 2 * n, win + 3 * n, win + 4 * n, win + 5 * n,
              win + 6 * n, win + 7 * n, win + 8 * n, win + 9 * n, cov, cov + n, cov + 2 * n,
              cov + 3 * n, cov + 4 * n, cov + 5 * n);
  for (int64_t i = 0; i < n; i++) { /* fewer than 3 neighbours: the identity */
    ok[i] = win[i] * kk > 2.5;
    if (!ok[i]) {
      cov[i] = cov[n + i] = cov[2 * n + i] = 1.0;
      cov[3 * n + i] = cov[4 * n + i] = cov[5 * n + i] = 0.0;
    }
  }
  eigen_inputs(n, cov, cov + n, cov + 2 * n, cov + 3 * n, cov + 4 * n, cov + 5 * n, eig,
               eig + n, eig + 2 * n, eig + 3 * n);
}

/* The normals from kp_normals_moments's covariances and their smallest eigenvalues lam
 * (eigenvectors), flipped towards the viewpoint; NaN rows where not ok or not finite (ok is
 * updated). work: 3 n doubles. */
KP_SIMD
void kp_normals_vectors(const double* restrict pts, int64_t n, const double* restrict cov,
                        const double* restrict lam, const double* restrict view,
                        uint8_t* restrict ok, double* restrict work, double* restrict normals) {
  eigenvectors(n, cov, cov + n, cov + 2 * n, cov + 3 * n, cov + 4 * n, cov + 5 * n, lam, work,
               work + n, work + 2 * n);
  for (int64_t i = 0; i < n; i++) {
    const double n0 = work[i], n1 = work[n + i], n2 = work[2 * n + i];
    const int good = ok[i] && isfinite(n0) && isfinite(n1) && isfinite(n2);
    ok[i] = (uint8_t)good;
    const double w0 = view[0] - pts[3 * i], w1 = view[1] - pts[3 * i + 1];
    const double w2 = view[2] - pts[3 * i + 2];
    const int flip = (((n0 * w0 + n2 * w2) + n1 * w1) + 0.0) < 0.0;
    normals[3 * i] = good ? (flip ? -n0 : n0) : NAN;
    normals[3 * i + 1] = good ? (flip ? -n1 : n1) : NAN;
    normals[3 * i + 2] = good ? (flip ? -n2 : n2) : NAN;
  }
}

/* ------------------------------------------------------------------------------------------
 * Box fit (features.fit_box, features.min_area_rectangle's hull)
 * ---------------------------------------------------------------------------------------- */

/* The points' coordinates in the plane frame F (3x3, row-major, columns e1, e2, normal) about
 * origin, as _arith.rotate3 computes them: ((q0 F0j + q1 F1j) + q2 F2j) + 0.0, q = p - origin.
 * uv: (n, 2) the first two, height: (n,) the third. */
void kp_plane_coordinates(const double* pts, int64_t n, const double* origin, const double* F,
                          double* uv, double* height) {
  for (int64_t i = 0; i < n; i++) {
    const double q0 = pts[3 * i] - origin[0], q1 = pts[3 * i + 1] - origin[1];
    const double q2 = pts[3 * i + 2] - origin[2];
    uv[2 * i] = ((q0 * F[0] + q1 * F[3]) + q2 * F[6]) + 0.0;
    uv[2 * i + 1] = ((q0 * F[1] + q1 * F[4]) + q2 * F[7]) + 0.0;
    height[i] = ((q0 * F[2] + q1 * F[5]) + q2 * F[8]) + 0.0;
  }
}

/* Points (u, v) in increasing u, then v: a quicksort of the pairs (median of three, the
 * smaller part first), insertion sort for short runs. */
static inline int before(const double* p, const double* q) {
  return p[0] < q[0] || (p[0] == q[0] && p[1] < q[1]);
}

static inline void swap_pair(double* p, double* q) {
  const double u = p[0], v = p[1];
  p[0] = q[0];
  p[1] = q[1];
  q[0] = u;
  q[1] = v;
}

static void sort_pairs(double* a, int64_t n) {
  while (n > 16) {
    double* mid = a + 2 * (n / 2);
    double* last = a + 2 * (n - 1);
    if (before(mid, a)) swap_pair(mid, a);
    if (before(last, mid)) swap_pair(last, mid);
    if (before(mid, a)) swap_pair(mid, a);
    const double pivot[2] = {mid[0], mid[1]};
    int64_t i = 0, j = n - 1;
    for (;;) { /* Hoare's partition: [0, j] <= pivot <= [j + 1, n) */
      while (before(a + 2 * i, pivot)) i++;
      while (before(pivot, a + 2 * j)) j--;
      if (i >= j) break;
      swap_pair(a + 2 * i, a + 2 * j);
      i++;
      j--;
    }
    const int64_t left = j + 1, right = n - left;
    if (left < right) {
      sort_pairs(a, left);
      a += 2 * left;
      n = right;
    } else {
      sort_pairs(a + 2 * left, right);
      n = left;
    }
  }
  for (int64_t i = 1; i < n; i++) {
    const double u = a[2 * i], v = a[2 * i + 1];
    int64_t j = i;
    for (; j > 0 && (u < a[2 * j - 2] || (u == a[2 * j - 2] && v < a[2 * j - 1])); j--) {
      a[2 * j] = a[2 * j - 2];
      a[2 * j + 1] = a[2 * j - 1];
    }
    a[2 * j] = u;
    a[2 * j + 1] = v;
  }
}

/* > 0 when o -> a -> b turns left (counter-clockwise). */
static double turn(const double* o, const double* a, const double* b) {
  return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
}

/* keep[i] = 0 where point i is left of each of the 8 edges (from a = (au, av) along
 * e = (eu, ev)) by more than sqrt(m2 / |e|^2), else 1. */
KP_SIMD __attribute__((noinline)) static void outside_octagon(
    int64_t n, const double* restrict uv, const double* restrict au, const double* restrict av,
    const double* restrict eu, const double* restrict ev, const double* restrict m2,
    uint8_t* restrict keep) {
  for (int64_t i = 0; i < n; i++) {
    const double u = uv[2 * i], v = uv[2 * i + 1];
    int inside = 1;
    for (int e = 0; e < 8; e++) {
      const double left = eu[e] * (v - av[e]) - ev[e] * (u - au[e]);
      inside &= (left > 0.0) & (left * left > m2[e]);
    }
    keep[i] = (uint8_t)!inside;
  }
}

/* Whether a lies more than d to the right of the line from o to b (o -> a -> b turns left). */
static inline int beyond(const double* o, const double* a, const double* b, double d) {
  const double t = turn(o, a, b), du = b[0] - o[0], dv = b[1] - o[1];
  return t > 0.0 && t * t > d * d * (du * du + dv * dv);
}

/* The convex hull of n points uv (n, 2), its vertices counter-clockwise in hull (up to n + 1
 * rows of 2); returns their count V (< 3: the points are collinear or coincide).
 *
 * The points more than 1 nm inside the octagon of the extreme points along the axes and
 * diagonals cannot be vertices and are left out first (Akl and Toussaint's heuristic; keep[i]
 * is 0 for those, 1 for the others); the rest are sorted by u then v and chained (Andrew's
 * monotone chain), a point no farther than `lo` outside the line through its neighbours
 * taken as on it (no vertex). When a vertex lies within `hi` of the line through its two
 * neighbours, which points are vertices is a matter of rounding: -V is returned (the
 * vertices are in hull all the same). work: 4 n + 2 doubles. */
int64_t kp_hull(const double* restrict uv, int64_t n, double lo, double hi, double* restrict hull,
                uint8_t* restrict keep, double* restrict work) {
  if (n <= 0) return 0;
  /* extremes along 8 directions, counter-clockwise from +u */
  int64_t ext[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  double best[8];
  for (int d = 0; d < 8; d++) best[d] = -INFINITY;
  for (int64_t i = 0; i < n; i++) {
    const double u = uv[2 * i], v = uv[2 * i + 1];
    const double s[8] = {u, u + v, v, v - u, -u, -(u + v), -v, u - v};
    for (int d = 0; d < 8; d++)
      if (s[d] > best[d]) {
        best[d] = s[d];
        ext[d] = i;
      }
  }
  int64_t poly[8], np_ = 0;
  for (int d = 0; d < 8; d++)
    if (np_ == 0 || ext[d] != poly[np_ - 1]) poly[np_++] = ext[d];
  while (np_ > 1 && poly[np_ - 1] == poly[0]) np_--;
  int usable = np_ >= 3;
  for (int e = 0; usable && e < np_; e++) { /* convex and counter-clockwise, else unused */
    const double* a = uv + 2 * poly[e];
    const double* b = uv + 2 * poly[(e + 1) % np_];
    const double* c = uv + 2 * poly[(e + 2) % np_];
    if (!(turn(a, b, c) >= 0.0)) usable = 0;
  }
  /* the octagon's edges (repeated to 8): inside when left of each by more than 1 nm */
  double au[8], av[8], eu[8], ev[8], m2[8];
  for (int e = 0; e < 8; e++) {
    const int k = usable ? e % (int)np_ : 0;
    const double* a = uv + 2 * poly[k];
    const double* b = uv + 2 * poly[(k + 1) % np_];
    au[e] = a[0];
    av[e] = a[1];
    eu[e] = b[0] - a[0];
    ev[e] = b[1] - a[1];
    m2[e] = 1e-18 * (eu[e] * eu[e] + ev[e] * ev[e]);
  }
  if (usable)
    outside_octagon(n, uv, au, av, eu, ev, m2, keep);
  else
    memset(keep, 1, (size_t)n);
  double* cand = work; /* (m, 2) the points that may be vertices */
  int64_t m = 0;
  for (int64_t i = 0; i < n; i++)
    if (keep[i]) {
      cand[2 * m] = uv[2 * i];
      cand[2 * m + 1] = uv[2 * i + 1];
      m++;
    }
  sort_pairs(cand, m);
  int64_t distinct = 0; /* repeated points dropped (the sort put them together) */
  for (int64_t j = 0; j < m; j++) {
    if (distinct > 0 && cand[2 * j] == cand[2 * distinct - 2] &&
        cand[2 * j + 1] == cand[2 * distinct - 1])
      continue;
    cand[2 * distinct] = cand[2 * j];
    cand[2 * distinct + 1] = cand[2 * j + 1];
    distinct++;
  }
  m = distinct;
  if (m < 3) {
    memcpy(hull, cand, (size_t)(2 * m) * sizeof(double));
    return m;
  }
  int64_t* chain = (int64_t*)(work + 2 * n); /* up to 2 m + 1 indices into cand */
  int64_t k = 0;
#define CONVEX(J) beyond(cand + 2 * chain[k - 2], cand + 2 * chain[k - 1], cand + 2 * (J), lo)
  for (int64_t j = 0; j < m; j++) { /* the lower hull, left to right */
    while (k >= 2 && !CONVEX(j)) k--;
    chain[k++] = j;
  }
  for (int64_t j = m - 2, lower = k + 1; j >= 0; j--) { /* the upper hull, right to left */
    while (k >= lower && !CONVEX(j)) k--;
    chain[k++] = j;
  }
#undef CONVEX
  k--; /* the last is the first */
  for (int64_t j = 0; j < k; j++) {
    hull[2 * j] = cand[2 * chain[j]];
    hull[2 * j + 1] = cand[2 * chain[j] + 1];
  }
  for (int64_t j = 0; j < k && k >= 3; j++) {
    const double* o = hull + 2 * ((j + k - 1) % k);
    const double* b = hull + 2 * ((j + 1) % k);
    if (!beyond(o, hull + 2 * j, b, hi)) return -k;
  }
  return k;
}

/* ------------------------------------------------------------------------------------------
 * VFH (vfh._pair_features of the centroid and each point, vfh._bin, the histograms)
 * ---------------------------------------------------------------------------------------- */

/* The first half of the pair features of (c, nc) and each point (pts, nrm: (n, 3)): with
 * d = p - c, f4 = |d| and a = n . d / f4, the cosines min(|a|, 1) whose arccos decide the
 * roles (x1 of nc, x2 of the point's normal). */
KP_SIMD
void kp_vfh_cosines(const double* restrict pts, const double* restrict nrm, int64_t n,
                    const double* restrict c, const double* restrict nc, double* restrict x1,
                    double* restrict x2) {
  for (int64_t i = 0; i < n; i++) {
    const double d0 = pts[3 * i] - c[0], d1 = pts[3 * i + 1] - c[1], d2 = pts[3 * i + 2] - c[2];
    const double f4 = sqrt(((d0 * d0 + d2 * d2) + d1 * d1) + 0.0);
    const double inv = 1.0 / (f4 > 0.0 ? f4 : 1.0);
    const double a1 = (((nc[0] * d0 + nc[2] * d2) + nc[1] * d1) + 0.0) * inv;
    const double a2 = (((nrm[3 * i] * d0 + nrm[3 * i + 2] * d2) + nrm[3 * i + 1] * d1) + 0.0) * inv;
    x1[i] = fabs(a1) > 1.0 ? 1.0 : fabs(a1); /* np.minimum's, NaN kept */
    x2[i] = fabs(a2) > 1.0 ? 1.0 : fabs(a2);
  }
}

/* The rest of the pair features, given swap (arccos x1 > arccos x2: the point's normal is u):
 * f2 = v . n', f3 and the arctan2 arguments of f1 (y = w . n', x = u . n'), and whether the pair
 * is valid (d and d x u not zero). */
KP_SIMD
void kp_vfh_features(const double* restrict pts, const double* restrict nrm, int64_t n,
                     const double* restrict c, const double* restrict nc,
                     const uint8_t* restrict swap, double* restrict f2, double* restrict f3,
                     double* restrict y, double* restrict x, uint8_t* restrict valid) {
  for (int64_t i = 0; i < n; i++) {
    double d0 = pts[3 * i] - c[0], d1 = pts[3 * i + 1] - c[1], d2 = pts[3 * i + 2] - c[2];
    const double f4 = sqrt(((d0 * d0 + d2 * d2) + d1 * d1) + 0.0);
    const int ok = f4 > 0.0;
    const double inv = 1.0 / (ok ? f4 : 1.0);
    const double m0 = nrm[3 * i], m1 = nrm[3 * i + 1], m2 = nrm[3 * i + 2];
    const double a1 = (((nc[0] * d0 + nc[2] * d2) + nc[1] * d1) + 0.0) * inv;
    const double a2 = (((m0 * d0 + m2 * d2) + m1 * d1) + 0.0) * inv;
    const int s = swap[i];
    const double u0 = s ? m0 : nc[0], u1 = s ? m1 : nc[1], u2 = s ? m2 : nc[2];
    const double o0 = s ? nc[0] : m0, o1 = s ? nc[1] : m1, o2 = s ? nc[2] : m2;
    d0 = s ? -d0 : d0;
    d1 = s ? -d1 : d1;
    d2 = s ? -d2 : d2;
    f3[i] = s ? -a2 : a1;
    double v0 = d1 * u2 - d2 * u1, v1 = d2 * u0 - d0 * u2, v2 = d0 * u1 - d1 * u0;
    const double v_norm = sqrt(((v0 * v0 + v2 * v2) + v1 * v1) + 0.0);
    const int good = ok && v_norm > 0.0;
    const double scale = good ? v_norm : 1.0;
    v0 = v0 / scale;
    v1 = v1 / scale;
    v2 = v2 / scale;
    const double w0 = u1 * v2 - u2 * v1, w1 = u2 * v0 - u0 * v2, w2 = u0 * v1 - u1 * v0;
    f2[i] = ((v0 * o0 + v2 * o2) + v1 * o1) + 0.0;
    y[i] = ((w0 * o0 + w2 * o2) + w1 * o1) + 0.0;
    x[i] = ((u0 * o0 + u2 * o2) + u1 * o1) + 0.0;
    valid[i] = (uint8_t)good;
  }
}

/* Bin b of value f among `bins` over [lo, lo + span]: floor(bins (f - lo) / span), clamped. */
static inline int64_t bin_of(double f, double lo, double span, int64_t bins) {
  const double t = floor((double)bins * (f - lo) / span);
  int64_t b = (int64_t)t;
  b = b > 0 ? b : 0;
  return b < bins - 1 ? b : bins - 1;
}

/* The three histograms of the valid pairs (f1 over [-pi, pi], span1 = 2 pi; f2, f3 over
 * [-1, 1]), `bins` each, as counts in hist (3 bins); returns the number of valid pairs. */
int64_t kp_vfh_histograms(const double* restrict f1, const double* restrict f2,
                          const double* restrict f3, const uint8_t* restrict valid, int64_t n,
                          int64_t bins, double lo1, double span1, int64_t* restrict hist) {
  for (int64_t k = 0; k < 3 * bins; k++) hist[k] = 0;
  int64_t count = 0;
  for (int64_t i = 0; i < n; i++) {
    if (!valid[i]) continue;
    count++;
    hist[bin_of(f1[i], lo1, span1, bins)]++;
    hist[bins + bin_of(f2[i], -1.0, 2.0, bins)]++;
    hist[2 * bins + bin_of(f3[i], -1.0, 2.0, bins)]++;
  }
  return count;
}
