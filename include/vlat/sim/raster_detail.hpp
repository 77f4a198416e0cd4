// vlat/sim/raster_detail.hpp -- the pieces of the triangle rasterizer behind sim/render.hpp.
//
// Unit meshes: a box is the cube [-1, 1]^3 (8 vertices, 6 quad faces); a cylinder is a regular
// 16-gon prism of half-height 1 along local z (32 vertices, 16 side quads and two 16-gon caps)
// whose perimeter equals the unit circle's: circumradius pi / (16 sin(pi/16)) = 1.00645, so its
// width over all view directions averages the circle's diameter and deviates from it by at most
// 1.3% (the inscribed 16-gon would be up to 1.9% narrower). A primitive scales the unit mesh by
// its half extents. Faces are convex planar polygons with an outward unit normal.
//
// Clipping: Sutherland-Hodgman against half-spaces a.x + d >= 0 in camera coordinates (the near
// plane z >= z_near and four guard-band planes that keep projected coordinates within
// [-W, 2W] x [-H, 2H], which bounds the fixed-point edge functions). An intersection is always
// computed from the inside vertex towards the outside one, so an edge shared by two faces is cut at
// bit-identical points in both.
//
// Triangles: vertices snapped to 1/256 pixel, integer edge functions
//   E_ab(p) = (b.x - a.x)(p.y - a.y) - (b.y - a.y)(p.x - a.x)
// evaluated at pixel centres (i + 1/2, j + 1/2) and stepped incrementally along rows, with the
// top-left fill rule (Direct3D's, as in Giesen, "Triangle rasterization in practice", 2013): a
// centre exactly on an edge belongs to the triangle only if the edge is a top or a left edge, so
// triangles that share an edge neither overlap nor leave a crack. Depth is 1/z, which is affine in
// screen space, interpolated from the vertices' 1/z.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <utility>

namespace vlat::sim::detail {

// ------------------------------------------------------------------------------------------------
// Unit meshes.

inline constexpr int cylinder_segments = 16;

// cos(2 pi j / 32) from the first quadrant by symmetry: even j are the 16-gon's vertices, odd j the
// directions of its side-face normals. Literal values so every platform builds the same mesh.
constexpr float cos32(int j) noexcept {
    constexpr float q[9] = {1.0f,
                            0.98078528040323044913f,
                            0.92387953251128675613f,
                            0.83146961230254523708f,
                            0.70710678118654752440f,
                            0.55557023301960222474f,
                            0.38268343236508977173f,
                            0.19509032201612826785f,
                            0.0f};
    j = ((j % 32) + 32) % 32;
    if (j <= 8) return q[j];
    if (j <= 16) return -q[16 - j];
    if (j <= 24) return -q[j - 16];
    return q[32 - j];
}
constexpr float sin32(int j) noexcept { return cos32(j - 8); }

struct unit_face {
    std::uint8_t first = 0, count = 0;        // range in unit_mesh::index
    std::array<float, 3> normal{};            // outward unit normal in the unit mesh's frame
    std::array<std::uint8_t, 2> plane_axes{};  // box faces: the two object axes spanning the face (patterns)
};

struct unit_mesh {
    static constexpr int max_vertices = 2 * cylinder_segments;
    static constexpr int max_faces = cylinder_segments + 2;
    static constexpr int max_face_vertices = cylinder_segments;
    int n_vertices = 0, n_faces = 0;
    std::array<std::array<float, 3>, max_vertices> vertex{};
    std::array<unit_face, max_faces> face{};
    std::array<std::uint8_t, 4 * cylinder_segments + 2 * cylinder_segments> index{};
};

constexpr unit_mesh make_unit_box() noexcept {
    unit_mesh m;
    m.n_vertices = 8;
    for (int k = 0; k < 8; ++k) m.vertex[k] = {(k & 1) ? 1.f : -1.f, (k & 2) ? 1.f : -1.f, (k & 4) ? 1.f : -1.f};
    // Vertex k has x = bit 0, y = bit 1, z = bit 2; each face lists its corners as a cycle.
    constexpr std::uint8_t faces[6][4] = {{1, 3, 7, 5}, {0, 4, 6, 2}, {2, 6, 7, 3}, {0, 1, 5, 4}, {4, 5, 7, 6}, {0, 2, 3, 1}};
    constexpr float normals[6][3] = {{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}, {0, 0, -1}};
    m.n_faces = 6;
    int at = 0;
    for (int f = 0; f < 6; ++f) {
        m.face[f].first = static_cast<std::uint8_t>(at);
        m.face[f].count = 4;
        m.face[f].normal = {normals[f][0], normals[f][1], normals[f][2]};
        m.face[f].plane_axes = f < 2 ? std::array<std::uint8_t, 2>{1, 2} : f < 4 ? std::array<std::uint8_t, 2>{0, 2} : std::array<std::uint8_t, 2>{0, 1};
        for (int k = 0; k < 4; ++k) m.index[at++] = faces[f][k];
    }
    return m;
}

constexpr unit_mesh make_unit_cylinder() noexcept {
    constexpr int n = cylinder_segments;
    constexpr float radius = 1.0064545427995640f;  // pi / (16 sin(pi/16)): perimeter 2 pi
    unit_mesh m;
    m.n_vertices = 2 * n;
    for (int k = 0; k < n; ++k) {
        m.vertex[k] = {radius * cos32(2 * k), radius * sin32(2 * k), -1.f};  // bottom ring
        m.vertex[n + k] = {radius * cos32(2 * k), radius * sin32(2 * k), 1.f};  // top ring
    }
    int at = 0;
    for (int k = 0; k < n; ++k) {  // side quad between angles k and k+1, normal at the mid-angle
        const int k1 = (k + 1) % n;
        m.face[k].first = static_cast<std::uint8_t>(at);
        m.face[k].count = 4;
        m.face[k].normal = {cos32(2 * k + 1), sin32(2 * k + 1), 0.f};
        m.index[at++] = static_cast<std::uint8_t>(k);
        m.index[at++] = static_cast<std::uint8_t>(k1);
        m.index[at++] = static_cast<std::uint8_t>(n + k1);
        m.index[at++] = static_cast<std::uint8_t>(n + k);
    }
    m.face[n] = {static_cast<std::uint8_t>(at), static_cast<std::uint8_t>(n), {0.f, 0.f, 1.f}, {0, 1}};
    for (int k = 0; k < n; ++k) m.index[at++] = static_cast<std::uint8_t>(n + k);
    m.face[n + 1] = {static_cast<std::uint8_t>(at), static_cast<std::uint8_t>(n), {0.f, 0.f, -1.f}, {0, 1}};
    for (int k = n - 1; k >= 0; --k) m.index[at++] = static_cast<std::uint8_t>(k);
    m.n_faces = n + 2;
    return m;
}

inline constexpr unit_mesh unit_box = make_unit_box();
inline constexpr unit_mesh unit_cylinder = make_unit_cylinder();

// ------------------------------------------------------------------------------------------------
// Polygon clipping in camera coordinates.

struct cam_vertex {
    float x, y, z;
};

struct clip_plane {
    float a, b, c, d;  // inside: a x + b y + c z + d >= 0
    float eval(const cam_vertex& p) const noexcept { return a * p.x + b * p.y + c * p.z + d; }
};

// A convex polygon: a face clipped against five planes gains at most one vertex per plane. Float
// rounding on nearly collinear vertices could in principle produce more crossings; clip_against
// never writes past the capacity (it drops the excess, a sub-pixel sliver in that case).
struct clip_polygon {
    static constexpr int capacity = 2 * unit_mesh::max_face_vertices + 5;
    int n = 0;
    std::array<cam_vertex, capacity> v;
};

// Keeps the part of `in` with plane.eval >= 0 (Sutherland-Hodgman for one plane).
inline void clip_against(const clip_polygon& in, const clip_plane& plane, clip_polygon& out) noexcept {
    out.n = 0;
    if (in.n == 0) return;
    cam_vertex prev = in.v[in.n - 1];
    float dprev = plane.eval(prev);
    for (int k = 0; k < in.n && out.n + 2 <= clip_polygon::capacity; ++k) {
        const cam_vertex cur = in.v[k];
        const float dcur = plane.eval(cur);
        const bool prev_in = dprev >= 0.f, cur_in = dcur >= 0.f;
        if (prev_in != cur_in) {
            // From the inside vertex towards the outside one: the same arithmetic whichever face
            // owns the edge and whichever direction the face walks it.
            const cam_vertex& pi = prev_in ? prev : cur;
            const cam_vertex& po = prev_in ? cur : prev;
            const float di = prev_in ? dprev : dcur, dout = prev_in ? dcur : dprev;
            const float t = di / (di - dout);
            out.v[out.n++] = {pi.x + t * (po.x - pi.x), pi.y + t * (po.y - pi.y), pi.z + t * (po.z - pi.z)};
        }
        if (cur_in) out.v[out.n++] = cur;
        prev = cur;
        dprev = dcur;
    }
}

// ------------------------------------------------------------------------------------------------
// Procedural patterns.

// In-plane object coordinates of the surface seen through pixel centre (u, v) of one face: with
// camera coordinates p = r(u, v) / iz, r = ((u - cx)/f, (v - cy)/f, 1), an object coordinate
// g.(p - t) (g the object axis, t the object origin, both in camera coordinates) is
//   (g_u u + g_v v + g_1) / iz - g.t,   g_u = g.x/f, g_v = g.y/f, g_1 = g.z - g.x cx/f - g.y cy/f,
// i.e. perspective-correct from the face's 1/z alone.
struct pattern_axis {
    float gu = 0, gv = 0, g1 = 0, offset = 0;  // offset = -g.t
};

struct face_pattern {
    pattern_axis a, b;
    float inv_period = 1;
    bool checker = false;           // else stripes along a
    std::uint32_t even = 0, odd = 0;  // packed colours of even and odd cells
};

// floor(x) for |x| < 2^22 in float arithmetic alone: adding and subtracting 1.5 * 2^23 rounds to
// the nearest integer, then one step down where that rounded up. (Beyond 2^22 the value is
// meaningless but defined; check_primitive keeps pattern coordinates below 2^20 cells.) Unlike
// std::floor and float-to-int conversion, this vectorises and has no out-of-range behaviour.
inline float floor_small(float x) noexcept {
    const float r = (x + 12582912.f) - 12582912.f;
    return r > x ? r - 1.f : r;
}
// floor(x) mod 2, as 0 or 1.
inline float cell_parity(float x) noexcept {
    const float f = floor_small(x);
    return f - 2.f * floor_small(0.5f * f);
}

// depth_span for a patterned face; v is row j's centre (j + 1/2).
inline void depth_span_pattern(float* z_row, std::uint32_t* colour_row, int i_begin, int i_end, int i_base, float z_base, float z_dx,
                               float v, face_pattern fp) noexcept {
    const float a_row = fp.a.gv * v + fp.a.g1, b_row = fp.b.gv * v + fp.b.g1;
    const float agu = fp.a.gu, bgu = fp.b.gu, aoff = fp.a.offset, boff = fp.b.offset, ip = fp.inv_period;
    const float use_b = fp.checker ? 1.f : 0.f;
    const std::uint32_t even = fp.even, odd = fp.odd;
    for (int i = i_begin; i < i_end; ++i) {
        const float iz = z_base + z_dx * float(i - i_base);
        const float old_z = z_row[i];
        const std::uint32_t old_colour = colour_row[i];
        const float u = float(i) + 0.5f;
        const float z = 1.f / (iz > 1e-12f ? iz : 1e-12f);
        const float a = (agu * u + a_row) * z + aoff, b = (bgu * u + b_row) * z + boff;
        const float pa = cell_parity(a * ip), pb = use_b * cell_parity(b * ip);
        const std::uint32_t colour = pa != pb ? odd : even;  // (cell_a + cell_b) odd, or cell_a odd for stripes
        const bool nearer = iz > old_z;
        z_row[i] = nearer ? iz : old_z;
        colour_row[i] = nearer ? colour : old_colour;
    }
}

// ------------------------------------------------------------------------------------------------
// Triangle rasterization.

// Depth test and write over pixels [i_begin, i_end) of one row: where 1/z = z_base + z_dx (i - i_base)
// is larger (nearer) than the z-buffer's, store it and the colour. Branch-free with all arguments
// by value, so compilers vectorise it.
inline void depth_span(float* z_row, std::uint32_t* colour_row, int i_begin, int i_end, int i_base, float z_base, float z_dx,
                       std::uint32_t colour) noexcept {
    for (int i = i_begin; i < i_end; ++i) {
        const float iz = z_base + z_dx * float(i - i_base);
        const float old_z = z_row[i];
        const std::uint32_t old_colour = colour_row[i];
        const bool nearer = iz > old_z;
        z_row[i] = nearer ? iz : old_z;
        colour_row[i] = nearer ? colour : old_colour;
    }
}

inline constexpr int subpixel_bits = 8;
inline constexpr std::int64_t subpixel_one = std::int64_t{1} << subpixel_bits;

// A projected vertex: position in 1/256 pixel, 1/z in 1/metres.
struct screen_vertex {
    std::int64_t x, y;
    float inv_z;
};

constexpr std::int64_t floor_div(std::int64_t a, std::int64_t b) noexcept {  // b > 0
    return a >= 0 ? a / b : -((-a + b - 1) / b);
}

constexpr std::int64_t orient2d(const screen_vertex& a, const screen_vertex& b, const screen_vertex& c) noexcept {
    return (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x);
}

// Calls span(j, i_begin, i_end, i_base, z_base, z_dx) for runs of pixels (i_begin <= i < i_end) of
// row j of the width x height image whose centres are covered by triangle (a, b, c) under the
// top-left rule, each covered pixel exactly once; the pixel's 1/z is z_base + z_dx * float(i - i_base).
// Either winding; zero-area triangles are skipped. Coordinates within the guard band (|x|, |y| <= 3 * 8192 px = 2^23 subpixels) keep
// every edge-function product below 2^48.
template <class Span>
inline void rasterize_triangle(screen_vertex a, screen_vertex b, screen_vertex c, int width, int height, Span&& span) {
    std::int64_t area = orient2d(a, b, c);
    if (area == 0) return;
    if (area < 0) {
        std::swap(b, c);
        area = -area;
    }
    constexpr std::int64_t half = subpixel_one / 2;
    // Pixel i's centre is i*S + S/2: the covered columns are those with centres in [min x, max x].
    const std::int64_t min_x = std::min({a.x, b.x, c.x}), max_x = std::max({a.x, b.x, c.x});
    const std::int64_t min_y = std::min({a.y, b.y, c.y}), max_y = std::max({a.y, b.y, c.y});
    const std::int64_t i0 = std::max<std::int64_t>(0, floor_div(min_x - half + subpixel_one - 1, subpixel_one));
    const std::int64_t i1 = std::min<std::int64_t>(width - 1, floor_div(max_x - half, subpixel_one));
    const std::int64_t j0 = std::max<std::int64_t>(0, floor_div(min_y - half + subpixel_one - 1, subpixel_one));
    const std::int64_t j1 = std::min<std::int64_t>(height - 1, floor_div(max_y - half, subpixel_one));
    if (i0 > i1 || j0 > j1) return;

    const screen_vertex p0{i0 * subpixel_one + half, j0 * subpixel_one + half, 0.f};
    // Edge p -> q (interior on the positive side): dE/dx = p.y - q.y, dE/dy = q.x - p.x. It is a
    // left edge if the interior lies to its right (dE/dx > 0) and a top edge if it is horizontal with
    // the interior below (dE/dx == 0, dE/dy > 0, y down). Other edges exclude their centres: bias -1.
    struct edge {
        std::int64_t step_x, step_y, row;
    };
    auto setup = [&](const screen_vertex& p, const screen_vertex& q) {
        const std::int64_t ex = p.y - q.y, ey = q.x - p.x;
        const bool top_left = ex > 0 || (ex == 0 && ey > 0);
        return edge{ex * subpixel_one, ey * subpixel_one, orient2d(p, q, p0) + (top_left ? 0 : -1)};
    };
    edge e0 = setup(b, c), e1 = setup(c, a), e2 = setup(a, b);

    // 1/z plane through the three vertices, per pixel step (computed in double, stepped in float).
    const double dx1 = double(b.x - a.x), dy1 = double(b.y - a.y), dx2 = double(c.x - a.x), dy2 = double(c.y - a.y);
    const double dz1 = double(b.inv_z) - a.inv_z, dz2 = double(c.inv_z) - a.inv_z;
    const double inv_area = 1.0 / double(area);
    const double zx = (dz1 * dy2 - dz2 * dy1) * inv_area * double(subpixel_one);
    const double zy = (dz2 * dx1 - dz1 * dx2) * inv_area * double(subpixel_one);
    const double z00 = double(a.inv_z) + ((dz1 * dy2 - dz2 * dy1) * double(p0.x - a.x) + (dz2 * dx1 - dz1 * dx2) * double(p0.y - a.y)) * inv_area;
    const float zx_f = float(zx);

    if (i1 - i0 < 4) {  // narrow: test every pixel of the bounding box
        for (std::int64_t j = j0; j <= j1; ++j) {
            std::int64_t w0 = e0.row, w1 = e1.row, w2 = e2.row;
            const float zrow = float(z00 + zy * double(j - j0));
            for (std::int64_t i = i0; i <= i1; ++i) {
                if ((w0 | w1 | w2) >= 0) span(int(j), int(i), int(i) + 1, int(i0), zrow, zx_f);
                w0 += e0.step_x;
                w1 += e1.step_x;
                w2 += e2.step_x;
            }
            e0.row += e0.step_y;
            e1.row += e1.step_y;
            e2.row += e2.step_y;
        }
        return;
    }

    // Wide: per row, the covered span is where all three w = row + k step_x are >= 0 (k = i - i0);
    // each edge with step_x > 0 bounds it below, with step_x < 0 above. The bound is estimated in
    // double and corrected with exact integer tests, so coverage is the same as testing every pixel.
    const std::int64_t n = i1 - i0 + 1;
    const edge* edges[3] = {&e0, &e1, &e2};
    double inv_step[3];
    for (int q = 0; q < 3; ++q) inv_step[q] = edges[q]->step_x != 0 ? 1.0 / double(edges[q]->step_x) : 0.0;
    for (std::int64_t j = j0; j <= j1; ++j) {
        std::int64_t lo = 0, hi = n - 1;
        for (int q = 0; q < 3 && lo <= hi; ++q) {
            const std::int64_t row = edges[q]->row, sx = edges[q]->step_x;
            if (sx > 0) {
                if (row < 0) {  // first k with row + k sx >= 0
                    std::int64_t k = std::int64_t(std::ceil(-double(row) * inv_step[q]));
                    while (k > 0 && row + (k - 1) * sx >= 0) --k;
                    while (row + k * sx < 0) ++k;
                    lo = std::max(lo, k);
                }
            } else if (sx < 0) {
                if (row < 0) {
                    hi = -1;
                } else {  // last k with row + k sx >= 0
                    std::int64_t k = std::int64_t(std::floor(-double(row) * inv_step[q]));
                    while (row + (k + 1) * sx >= 0) ++k;
                    while (k >= 0 && row + k * sx < 0) --k;
                    hi = std::min(hi, k);
                }
            } else if (row < 0) {
                hi = -1;
            }
        }
        const float zrow = float(z00 + zy * double(j - j0));
        if (lo <= hi) span(int(j), int(i0 + lo), int(i0 + hi + 1), int(i0), zrow, zx_f);
        e0.row += e0.step_y;
        e1.row += e1.step_y;
        e2.row += e2.step_y;
    }
}

}  // namespace vlat::sim::detail
