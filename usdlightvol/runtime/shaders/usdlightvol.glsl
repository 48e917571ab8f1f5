// usdlightvol.glsl -- run-time light volumes of a usdlightvol runtime export (GLSL 3.30+ / ES 3.00+).
//
// Computes what usdlightvol.evaluate computes: E(n)/pi per colour channel, from
//   * the baked volumes in one half-float RGBA 3D atlas (texture 0 = L0.rgb, L1r.z;
//     1 = L1r.x, L1g.x, L1b.x, L1g.z; 2 = L1r.y, L1g.y, L1b.y, L1b.z), blended as the
//     reference system does: additive volumes first (at most lv_counts.z of them summed), then
//     the two highest-weight regular volumes containing the point, the first faded over the
//     second by its edge mask; outside every volume 0;
//   * each volume's L1 rotated by its `rotation` (volumes moved after the bake) and tinted by
//     colour x intensity;
//   * the point light volumes (point, spot, rect, disk), added on top, each light with a
//     baked-shadow slot (0-3) times that channel of the volumes' shadow masks, blended with the
//     same weights as the SH over the two regular volumes (a volume without a mask counts as 1,
//     additive volumes' masks are not used, 1 outside every regular volume);
//   * one of three evaluation modes: LV_MODE_LINEAR L0 + dot(L1, n), LV_MODE_GEOMERICS
//     (non-linear L1), LV_MODE_ZH3 (hallucinated ZH3).
//
// Data (usdlightvol.runtime.shader_buffers packs it from the JSON export):
//   uniform sampler3D lv_atlas            the atlas, RGBA16F, W x H x D texels
//   uniform block LVData { ivec4 lv_counts; vec4 lv_volumes[]; vec4 lv_lights[]; }
//     lv_counts = (volumes, additive volumes (the first ones), additive max overdraw, lights)
//     per volume LV_VOLUME_VEC4S rows: 0-3 rows of worldToLocal (row-vector convention, so
//     mat4(rows) maps column vectors), 4-6 uvwMin per texture, 7-9 uvwScale per texture,
//     10 (colour x intensity, additive), 11 (1 / blend width in local units per axis),
//     12-14 rows of the L1 rotation, 15 (shadow mask uvwMin, 1 if the volume has a mask else 0),
//     16 (shadow mask uvwScale, 0)
//     per light LV_LIGHT_VEC4S rows: (position, kind 0 point 1 spot 2 rect 3 disk),
//     (colour, rangeSquared), (direction, cosConeAngle), (axisU, cosSmoothStart), (axisV, size),
//     (shadow slot 0-3 or -1 unshadowed, 0, 0, 0)
//
// Sampling: by default the trilinear filter is done here from texelFetch, exactly as
// usdlightvol.evaluate does it (texel centres, clamped at the atlas border).  Define
// LV_HARDWARE_FILTER to use texture() with GL_LINEAR instead (faster; GPUs interpolate with
// about 8 bits of sub-texel weight).  Define LV_MAX_VOLUMES / LV_MAX_LIGHTS to change the
// array sizes (defaults 32 / 32) and LV_NO_UNIFORMS to declare lv_atlas and LVData yourself.
// Include after the #version line.  Entry point:  vec3 lv_irradiance(vec3 p, vec3 n, int mode).

#ifndef LV_MAX_VOLUMES
#define LV_MAX_VOLUMES 32
#endif
#ifndef LV_MAX_LIGHTS
#define LV_MAX_LIGHTS 32
#endif
#define LV_VOLUME_VEC4S 17
#define LV_LIGHT_VEC4S 6
#define LV_MODE_LINEAR 0
#define LV_MODE_GEOMERICS 1
#define LV_MODE_ZH3 2
#define LV_INSIDE_TOLERANCE 1e-4
#define LV_PI 3.14159265358979

#ifndef LV_NO_UNIFORMS
uniform highp sampler3D lv_atlas;
layout(std140) uniform LVData {
    ivec4 lv_counts;
    vec4 lv_volumes[LV_MAX_VOLUMES * LV_VOLUME_VEC4S];
    vec4 lv_lights[LV_MAX_LIGHTS * LV_LIGHT_VEC4S];
};
#endif

struct LVSH { vec3 L0; vec3 r; vec3 g; vec3 b; };   // L0 and the L1 vector of each channel

LVSH lv_zero() { LVSH s; s.L0 = vec3(0.0); s.r = vec3(0.0); s.g = vec3(0.0); s.b = vec3(0.0); return s; }

LVSH lv_madd(LVSH acc, LVSH s, vec3 w) {   // acc + s * w (w per channel)
    acc.L0 += s.L0 * w; acc.r += s.r * w.x; acc.g += s.g * w.y; acc.b += s.b * w.z; return acc;
}

vec4 lv_fetch(vec3 uvw) {
#ifdef LV_HARDWARE_FILTER
    return texture(lv_atlas, uvw);
#else
    ivec3 size = textureSize(lv_atlas, 0);
    vec3 t = uvw * vec3(size) - 0.5;
    vec3 i0 = floor(t);
    vec3 f = t - i0;
    ivec3 b = ivec3(i0);
    ivec3 hi = size - 1;
    vec4 acc = vec4(0.0);
    for (int dz = 0; dz < 2; dz++)
        for (int dy = 0; dy < 2; dy++)
            for (int dx = 0; dx < 2; dx++) {
                ivec3 ij = clamp(b + ivec3(dx, dy, dz), ivec3(0), hi);
                float w = (dx == 1 ? f.x : 1.0 - f.x) * (dy == 1 ? f.y : 1.0 - f.y) * (dz == 1 ? f.z : 1.0 - f.z);
                acc += w * texelFetch(lv_atlas, ij, 0);
            }
    return acc;
#endif
}

vec3 lv_local(int v, vec3 p) {
    int o = v * LV_VOLUME_VEC4S;
    mat4 w2l = mat4(lv_volumes[o], lv_volumes[o + 1], lv_volumes[o + 2], lv_volumes[o + 3]);
    return (w2l * vec4(p, 1.0)).xyz;
}

bool lv_inside(vec3 local) { return all(lessThanEqual(abs(local), vec3(0.5 + LV_INSIDE_TOLERANCE))); }

// whether volume v takes part at local point l: inside it, and not at colour x intensity 0
// (a volume turned off is skipped, as the reference system does, not a black hole)
bool lv_takes(int v, vec3 local) {
    return lv_inside(local) && any(notEqual(lv_volumes[v * LV_VOLUME_VEC4S + 10].xyz, vec3(0.0)));
}

float lv_edge_mask(int v, vec3 local) {
    vec3 inv = lv_volumes[v * LV_VOLUME_VEC4S + 11].xyz;
    vec3 d = min(local + 0.5, 0.5 - local);
    vec3 f = clamp(d * inv, 0.0, 1.0);
    f = mix(f, vec3(1.0), greaterThanEqual(inv, vec3(1e29)));   // hard edge
    return f.x * f.y * f.z;
}

LVSH lv_sample_volume(int v, vec3 local) {
    int o = v * LV_VOLUME_VEC4S;
    vec3 rel = clamp(local + 0.5, 0.0, 1.0);
    vec4 t0 = lv_fetch(lv_volumes[o + 4].xyz + rel * lv_volumes[o + 7].xyz);
    vec4 t1 = lv_fetch(lv_volumes[o + 5].xyz + rel * lv_volumes[o + 8].xyz);
    vec4 t2 = lv_fetch(lv_volumes[o + 6].xyz + rel * lv_volumes[o + 9].xyz);
    vec3 r = vec3(t1.x, t2.x, t0.w), g = vec3(t1.y, t2.y, t1.w), b = vec3(t1.z, t2.z, t2.w);
    vec3 R0 = lv_volumes[o + 12].xyz, R1 = lv_volumes[o + 13].xyz, R2 = lv_volumes[o + 14].xyz;
    vec3 c = lv_volumes[o + 10].xyz;
    LVSH s;
    s.L0 = t0.xyz * c;
    s.r = (r.x * R0 + r.y * R1 + r.z * R2) * c.x;     // row vector times rotation
    s.g = (g.x * R0 + g.y * R1 + g.z * R2) * c.y;
    s.b = (b.x * R0 + b.y * R1 + b.z * R2) * c.z;
    return s;
}

vec4 lv_sample_mask(int v, vec3 local) {          // baked-shadow channels (slots 0-3), 1 without a mask
    int o = v * LV_VOLUME_VEC4S;
    if (lv_volumes[o + 15].w < 0.5) return vec4(1.0);
    vec3 rel = clamp(local + 0.5, 0.0, 1.0);
    return clamp(lv_fetch(lv_volumes[o + 15].xyz + rel * lv_volumes[o + 16].xyz), 0.0, 1.0);
}

// The volumes' SH at p, and in `mask` their blended shadow channels (the regular volumes'
// weights; 1 outside every regular volume).
LVSH lv_volumes_sh(vec3 p, out vec4 mask) {
    LVSH acc = lv_zero();
    mask = vec4(1.0);
    int count = lv_counts.x, additive = lv_counts.y, overdraw = lv_counts.z;
    int used = 0;
    for (int v = 0; v < additive; v++) {
        if (used >= overdraw) break;
        vec3 l = lv_local(v, p);
        if (lv_takes(v, l)) { acc = lv_madd(acc, lv_sample_volume(v, l), vec3(1.0)); used++; }
    }
    int a = -1, b = -1;
    vec3 la = vec3(0.0), lb = vec3(0.0);
    for (int v = additive; v < count; v++) {
        vec3 l = lv_local(v, p);
        if (lv_takes(v, l)) {
            if (a < 0) { a = v; la = l; } else { b = v; lb = l; break; }
        }
    }
    if (a < 0) return acc;                         // outside every regular volume: 0
    if (b < 0) { mask = lv_sample_mask(a, la); return lv_madd(acc, lv_sample_volume(a, la), vec3(1.0)); }
    float m = lv_edge_mask(a, la);
    mask = lv_sample_mask(a, la) * m + lv_sample_mask(b, lb) * (1.0 - m);
    acc = lv_madd(acc, lv_sample_volume(a, la), vec3(m));
    return lv_madd(acc, lv_sample_volume(b, lb), vec3(1.0 - m));
}

LVSH lv_volumes_sh(vec3 p) { vec4 mask; return lv_volumes_sh(p, mask); }

// ---- point light volumes: unit-radiance (a0, a1 in the light's frame) per model ----------

float lv_edge(float offset, float len, float along, float h2) {   // (atan(B/rho) - atan(A/rho)) / rho
    float rho2 = offset * offset + h2;
    float rho = sqrt(rho2);
    return atan(rho * len, rho2 + along) / rho;
}

vec3 lv_rect(vec3 q, float a, float b) {        // rectangle [-a, a] x [-b, b], q = (x, y, h)
    float s = q.z > 0.0 ? 0.25 / LV_PI : 0.0;
    float h = max(q.z, 1e-12);
    float h2 = h * h;
    float xa = -a - q.x, xb = a - q.x, ya = -b - q.y, yb = b - q.y;
    float xx = xa * xb, yy = ya * yb;
    float g0 = lv_edge(ya, 2.0 * a, xx, h2), g2 = lv_edge(yb, 2.0 * a, xx, h2);
    float g1 = lv_edge(xb, 2.0 * b, yy, h2), g3 = lv_edge(xa, 2.0 * b, yy, h2);
    return vec3(s * h * (g3 - g1), s * h * (g0 - g2), s * (ya * g0 - yb * g2 - xb * g1 + xa * g3));
}

vec3 lv_quad(vec3 q, vec3 u, vec3 v, vec3 t1, vec3 t2) {   // parallelogram, Lambert's formula
    vec2 c[4];
    c[0] = vec2(dot(-u - v, t1), dot(-u - v, t2));
    c[1] = vec2(dot(u - v, t1), dot(u - v, t2));
    c[2] = vec2(dot(u + v, t1), dot(u + v, t2));
    c[3] = vec2(dot(-u + v, t1), dot(-u + v, t2));
    vec2 e0 = c[1] - c[0], e1 = c[2] - c[1];
    if (e0.x * e1.y - e0.y * e1.x < 0.0) { vec2 t = c[1]; c[1] = c[3]; c[3] = t; }   // reversed order
    float s = q.z > 0.0 ? 0.25 / LV_PI : 0.0;
    float hp = max(q.z, 1e-12);
    float hp2 = hp * hp;
    vec3 acc = vec3(0.0);
    for (int k = 0; k < 4; k++) {
        vec2 e = c[(k + 1) % 4] - c[k];
        float ax = c[k].x - q.x, ay = c[k].y - q.y;
        float cz = ax * e.y - ay * e.x;
        float d = ax * (ax + e.x) + ay * (ay + e.y) + hp2;
        float cn = sqrt(hp2 * dot(e, e) + cz * cz);
        float f = atan(cn, d) / cn;
        acc += f * vec3(e.y, e.x, cz);
    }
    return vec3(-s * hp * acc.x, s * hp * acc.y, -s * acc.z);
}

vec3 lv_disk(vec3 q, float rd) {                // circular disk of radius rd
    float h = max(q.z, 1e-12);
    float h2 = h * h;
    float rho2 = q.x * q.x + q.y * q.y;
    float rho = sqrt(rho2);
    float rd2 = rd * rd;
    float s = h2 + rho2 + rd2;
    float dd = sqrt(((rho - rd) * (rho - rd) + h2) * ((rho + rd) * (rho + rd) + h2));
    dd = max(dd, h * (rho + rd));
    float g = q.z > 0.0 ? -0.5 * rd2 : 0.0;
    float axial = g * (dd + h2 + (rd2 - rho2)) / ((dd + s) * dd);
    float radial = (2.0 * g) * h / (dd * (s + dd));
    return vec3(radial * q.x, radial * q.y, axial);
}

// The point lights at p; a light with shadow slot s >= 0 is multiplied by mask[s].
LVSH lv_lights_sh(vec3 p, vec4 mask) {
    LVSH acc = lv_zero();
    for (int i = 0; i < lv_counts.w; i++) {
        int o = i * LV_LIGHT_VEC4S;
        vec3 pos = lv_lights[o].xyz;
        int kind = int(lv_lights[o].w + 0.5);
        vec3 colour = lv_lights[o + 1].xyz;
        float r2 = lv_lights[o + 1].w;
        vec3 d = p - pos;
        float d2 = dot(d, d);
        if (!(d2 < r2)) continue;
        vec3 axis = normalize(lv_lights[o + 2].xyz);
        float a0;
        vec3 a1;                                     // world axes
        if (kind <= 1) {                             // point, spot: sphere of radius s
            float s2 = max(lv_lights[o + 4].w, 1e-30);
            s2 *= s2;
            float q = max(d2, s2);
            a0 = 0.5 * s2 / q;
            float rq = inversesqrt(q);
            float k = -a0 * rq;
            if (kind == 1) {
                float cut = acos(clamp(lv_lights[o + 2].w, -1.0, 1.0));
                float start = min(acos(clamp(lv_lights[o + 3].w, -1.0, 1.0)), cut);
                float width = cut - start;
                float inv_width = width > 0.0 ? 1.0 / width : 1e30;
                float c = dot(d, axis) * rq;
                float t = clamp((acos(clamp(c, -1.0, 1.0)) - start) * inv_width, 0.0, 1.0);
                float m = 1.0 - t * t * (3.0 - 2.0 * t);
                a0 *= m;
                k *= m;
            }
            a1 = k * d;
        } else {
            vec3 u = lv_lights[o + 3].xyz, v = lv_lights[o + 4].xyz;
            vec3 t1 = u / max(length(u), 1e-30);
            vec3 t2 = cross(axis, t1);
            vec3 q = vec3(dot(d, t1), dot(d, t2), dot(d, axis));
            vec3 f;
            if (kind == 3) f = lv_disk(q, lv_lights[o + 4].w);
            else if (abs(dot(u, v)) <= 1e-6 * length(u) * length(v)) f = lv_rect(q, length(u), length(v));
            else f = lv_quad(q, u, v, t1, t2);
            a0 = length(f);
            a1 = f.x * t1 + f.y * t2 + f.z * axis;
        }
        float t = clamp(4.0 / 3.0 - d2 * (4.0 / 3.0) / r2, 0.0, 1.0);
        float w = t * t * (3.0 - 2.0 * t);
        int slot = int(floor(lv_lights[o + 5].x + 0.5));
        if (slot >= 0 && slot < 4) w *= mask[slot];
        LVSH s;
        s.L0 = vec3(a0 * w * (1.0 + 1e-5));
        s.r = a1 * w; s.g = a1 * w; s.b = a1 * w;
        acc = lv_madd(acc, s, colour);
    }
    return acc;
}

// ---- evaluation modes ---------------------------------------------------------------------

float lv_geomerics1(float L0, vec3 L1, vec3 n) {
    if (L0 <= 0.0) return 0.0;
    float len = length(L1);
    float r = min(0.5 * len / L0, 1.0);
    float q = clamp(0.5 * dot(L1, n) / max(len, 1e-30) + 0.5, 0.0, 1.0);
    float p = 1.0 + 2.0 * r;
    float a = (1.0 - r) / (1.0 + r);
    return L0 * (a + (1.0 - a) * (p + 1.0) * pow(q, p));
}

float lv_zh3_1(float L0, vec3 L1, vec3 axis, vec3 n) {
    float lin = L0 + dot(L1, n);
    if (L0 <= 0.0) return lin;
    float rho = 0.8660254037844386 * abs(dot(L1, axis)) / L0;
    float z = dot(axis, n);
    return lin + 0.2795084971874737 * L0 * (0.08 * rho + 0.6 * rho * rho) * (3.0 * z * z - 1.0);
}

vec3 lv_evaluate(LVSH s, vec3 n, int mode) {
    if (mode == LV_MODE_GEOMERICS)
        return vec3(lv_geomerics1(s.L0.x, s.r, n), lv_geomerics1(s.L0.y, s.g, n), lv_geomerics1(s.L0.z, s.b, n));
    if (mode == LV_MODE_ZH3) {
        vec3 lum = 0.2126 * s.r + 0.7152 * s.g + 0.0722 * s.b;
        vec3 axis = lum / max(length(lum), 1e-30);
        return vec3(lv_zh3_1(s.L0.x, s.r, axis, n), lv_zh3_1(s.L0.y, s.g, axis, n), lv_zh3_1(s.L0.z, s.b, axis, n));
    }
    return s.L0 + vec3(dot(s.r, n), dot(s.g, n), dot(s.b, n));
}

LVSH lv_lights_sh(vec3 p) { return lv_lights_sh(p, vec4(1.0)); }   // unshadowed

LVSH lv_sh(vec3 p) {                               // volumes and (shadowed) point lights at world point p
    vec4 mask;
    LVSH s = lv_volumes_sh(p, mask);
    return lv_madd(s, lv_lights_sh(p, mask), vec3(1.0));
}

// E(n)/pi at world point p (stage units) for unit normal n; times albedo = diffuse colour.
vec3 lv_irradiance(vec3 p, vec3 n, int mode) { return lv_evaluate(lv_sh(p), n, mode); }
