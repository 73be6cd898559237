"""GLSL 330 sources of the viewer (lit primitives, floor, contact-shadow blobs, sky, trail, wall)."""

# x^(1/2.2) on [0, 1] from three nested square roots (|error| < 0.25/255; 1.0 maps to 0.9991): a
# software renderer (llvmpipe) spends most of this shader in pow's exp2/log2 polynomials otherwise.
GAMMA_GLSL = """
vec3 to_display(vec3 c) {
    vec3 s1 = sqrt(c), s2 = sqrt(s1), s3 = sqrt(s2);
    return 0.94568441 * s1 + 0.12779714 * s2 - 0.02009524 * s3 - 0.05426193 * c;
}
"""

LIT_FS = """
#version 330
in vec3 v_p; in vec3 v_n; flat in vec3 v_c;        // colours are per primitive (or tool part)
uniform vec3 u_eye; uniform vec3 u_light;            // u_light: unit vector toward the key light
uniform float u_alpha; uniform vec4 u_tint; uniform int u_mode;
out vec4 f_color;
""" + GAMMA_GLSL + """
void main() {
    if (u_mode == 1) { f_color = vec4(v_c, 1.0); return; }            // flat id colours (tests)
    vec3 N = normalize(v_n);
    if (!gl_FrontFacing) N = -N;
    vec3 V = normalize(u_eye - v_p);
    vec3 albedo = mix(v_c, u_tint.rgb, u_tint.a);
    vec3 sky = vec3(0.62, 0.70, 0.82), ground = vec3(0.34, 0.31, 0.28);
    vec3 amb = mix(ground, sky, 0.5 + 0.5 * N.z);
    float diff = max(dot(N, u_light), 0.0);
    float fill = max(dot(N, vec3(-0.6189, 0.7220, 0.3094)), 0.0);      // unit (-0.6, 0.7, 0.3)
    vec3 H = normalize(u_light + V);
    float h1 = max(dot(N, H), 0.0), h2 = h1 * h1, h4 = h2 * h2, h8 = h4 * h4, h32 = h8 * h8 * h8 * h8;
    float spec = h32 * h8 * 0.22 * step(0.0, diff);                    // (N.H)^40
    float e = 1.0 - max(dot(N, V), 0.0);
    float rim = e * e * e;
    vec3 c = albedo * (0.55 * amb + 0.95 * diff * vec3(1.0, 0.96, 0.9) + 0.22 * fill * vec3(0.8, 0.85, 1.0))
           + spec + 0.18 * rim * sky;
    f_color = vec4(to_display(c), u_alpha);
}
"""

# The translucent IK-only ghost: key light and sky/ground ambient, straight in display space (its
# colour comes in sRGB), no specular, rim or gamma: ~40 % cheaper per pixel than LIT_FS.
GHOST_FS = """
#version 330
in vec3 v_p; in vec3 v_n; flat in vec3 v_c;
uniform vec3 u_light; uniform float u_alpha;
out vec4 f_color;
void main() {
    vec3 N = normalize(v_n);
    float k = 0.60 + 0.20 * N.z + 0.40 * max(dot(N, u_light), 0.0);
    f_color = vec4(min(v_c * k, 1.0), u_alpha);
}
"""

CAPSULE_VS = """
#version 330
in vec3 in_dir; in float in_end;
in vec4 i_a; in vec4 i_b; in vec3 i_col;
uniform mat4 u_vp;
out vec3 v_p; out vec3 v_n; flat out vec3 v_c;
void main() {
    vec3 ax = i_b.xyz - i_a.xyz;
    float L = length(ax);
    vec3 z = L > 1e-6 ? ax / L : vec3(0.0, 0.0, 1.0);
    vec3 t = abs(z.z) < 0.9 ? vec3(0.0, 0.0, 1.0) : vec3(1.0, 0.0, 0.0);
    vec3 x = normalize(cross(t, z));
    vec3 y = cross(z, x);
    vec3 n = x * in_dir.x + y * in_dir.y + z * in_dir.z;
    float r = mix(i_a.w, i_b.w, in_end);
    // Tilt side normals of a tapered capsule toward the thinner end's cone.
    float slope = L > 1e-6 ? (i_a.w - i_b.w) / L : 0.0;
    vec3 nn = normalize(n + z * slope * (1.0 - abs(in_dir.z)));
    v_p = mix(i_a.xyz, i_b.xyz, in_end) + r * n;
    v_n = nn; v_c = i_col;
    gl_Position = u_vp * vec4(v_p, 1.0);
}
"""

ELLIPSOID_VS = """
#version 330
in vec3 in_pos; in vec3 in_n;
in vec3 i_c; in vec3 i_ax; in vec3 i_ay; in vec3 i_az; in vec3 i_col;
uniform mat4 u_vp;
out vec3 v_p; out vec3 v_n; flat out vec3 v_c;
void main() {
    // The axes are orthogonal (a rotation times a diagonal scale): A^-T = A with each column
    // divided by its squared length.
    mat3 A = mat3(i_ax, i_ay, i_az);
    v_p = i_c + A * in_pos;
    v_n = normalize(i_ax * (in_n.x / dot(i_ax, i_ax)) + i_ay * (in_n.y / dot(i_ay, i_ay))
                    + i_az * (in_n.z / dot(i_az, i_az)));
    v_c = i_col;
    gl_Position = u_vp * vec4(v_p, 1.0);
}
"""

MESH_VS = """
#version 330
in vec3 in_pos; in vec3 in_n; in vec3 in_col;
uniform mat4 u_vp; uniform mat4 u_model; uniform vec3 u_color_override; uniform int u_override;
out vec3 v_p; out vec3 v_n; flat out vec3 v_c;
void main() {
    vec4 p = u_model * vec4(in_pos, 1.0);
    v_p = p.xyz;
    v_n = mat3(u_model) * in_n;
    v_c = u_override == 1 ? u_color_override : in_col;
    gl_Position = u_vp * p;
}
"""

FLOOR_VS = """
#version 330
in vec2 in_xy;
uniform mat4 u_vp;
out vec3 v_p;
void main() { v_p = vec3(in_xy, 0.0); gl_Position = u_vp * vec4(v_p, 1.0); }
"""

FLOOR_FS = """
#version 330
in vec3 v_p;
uniform vec3 u_eye; uniform vec3 u_fog;
out vec4 f_color;
float grid(vec2 p, float spacing, float width) {
    vec2 g = p / spacing;
    vec2 w = fwidth(g);
    vec2 f = abs(fract(g - 0.5) - 0.5) / max(w, 1e-5);
    return (1.0 - min(min(f.x, f.y) / width, 1.0)) * clamp(1.5 - 2.0 * max(w.x, w.y), 0.0, 1.0);
}
void main() {
    vec3 base = vec3(0.80, 0.78, 0.74);
    float minor = grid(v_p.xy, 0.25, 1.0);
    float major = grid(v_p.xy, 1.0, 1.6);
    vec3 c = base * (1.0 - 0.10 * minor - 0.22 * major);
    vec2 axis_w = fwidth(v_p.xy) * 1.5;
    c = mix(c, vec3(0.75, 0.33, 0.30), 0.55 * (1.0 - smoothstep(0.0, axis_w.y, abs(v_p.y))) * step(0.0, v_p.x));
    c = mix(c, vec3(0.33, 0.62, 0.35), 0.55 * (1.0 - smoothstep(0.0, axis_w.x, abs(v_p.x))) * step(0.0, v_p.y));
    float d = length(v_p.xy - u_eye.xy);
    c = mix(c, u_fog, smoothstep(6.0, 20.0, d));
    f_color = vec4(pow(c, vec3(1.0 / 2.2)), 1.0);
}
"""

# Contact shadows: every primitive as a capsule, seen along the light onto the floor (a point at
# height z lands shifted by u_dir·z), drawn as one quad per capsule into a small floor-aligned
# occlusion map with MIN blending (the darkest occluder wins). Per texel: the box-blurred coverage of
# the capsule's footprint, its blur growing with the primitive's height above the floor (a wide
# penumbra) plus a tight contact term where it nearly touches the floor.
BLOB_VS = """
#version 330
in vec2 in_corner;
in vec4 i_a; in vec4 i_b;
uniform vec4 u_rect; uniform vec2 u_dir;
out vec2 v_xy;
flat out vec4 v_ab; flat out vec4 v_rz;
float wide(float h) { return max(min(0.007 + 0.32 * h, 0.22), 0.025); }
void main() {
    vec2 A = i_a.xy - u_dir * i_a.z, B = i_b.xy - u_dir * i_b.z;
    float reach = max(i_a.w + wide(max(i_a.z - i_a.w, 0.0)), i_b.w + wide(max(i_b.z - i_b.w, 0.0)));
    v_xy = mix(min(A, B) - reach, max(A, B) + reach, in_corner * 0.5 + 0.5);
    v_ab = vec4(A, B);
    v_rz = vec4(i_a.w, i_b.w, i_a.z, i_b.z);
    gl_Position = vec4((v_xy - u_rect.xy) / u_rect.zw * 2.0 - 1.0, 0.0, 1.0);
}
"""

BLOB_FS = """
#version 330
in vec2 v_xy;
flat in vec4 v_ab; flat in vec4 v_rz;
out vec4 f_color;
// A strip of half-width r at distance s, box-blurred by half-width w, with smoothed edges.
float cover(float s, float r, float w) { return smoothstep(0.0, 1.0, clamp((min(s + w, r) - max(s - w, -r)) / (2.0 * w), 0.0, 1.0)); }
void main() {
    vec2 A = v_ab.xy, AB = v_ab.zw - v_ab.xy;
    float t = clamp(dot(v_xy - A, AB) / max(dot(AB, AB), 1e-10), 0.0, 1.0);
    float s = length(v_xy - A - AB * t);
    float r = mix(v_rz.x, v_rz.y, t);
    float h = max(mix(v_rz.z, v_rz.w, t) - r, 0.0);                 // gap under the primitive
    float occ = 0.5 * cover(s, r, min(0.007 + 0.32 * h, 0.22)) * clamp(1.15 - 0.45 * h, 0.25, 1.0)
              + 0.45 * cover(s, r, 0.03) * (1.0 - smoothstep(0.0, 0.12, h));
    f_color = vec4(1.0 - min(occ, 0.8), 0.0, 0.0, 1.0);
}
"""

SHADOW_FS = """
#version 330
in vec3 v_p;
uniform sampler2D u_occ; uniform vec4 u_shadow_rect;
out vec4 f_color;
void main() {
    vec2 uv = (v_p.xy - u_shadow_rect.xy) / u_shadow_rect.zw;
    vec2 e = min(uv, 1.0 - uv);
    float k = mix(1.0, texture(u_occ, uv).r, smoothstep(0.0, 0.06, min(e.x, e.y)));
    f_color = vec4(k, k, k, 1.0);      // multiplied onto the floor
}
"""

SKY_VS = """
#version 330
in vec2 in_xy;
out float v_y;
void main() { v_y = in_xy.y; gl_Position = vec4(in_xy, 0.9999, 1.0); }
"""

SKY_FS = """
#version 330
in float v_y;
uniform vec3 u_top; uniform vec3 u_bottom; uniform float u_horizon;
out vec4 f_color;
void main() { f_color = vec4(mix(u_bottom, u_top, smoothstep(u_horizon, u_horizon + 1.2, v_y)), 1.0); }
"""

TRAIL_VS = """
#version 330
in vec3 in_pos; in float in_a;
uniform mat4 u_vp;
out float v_a;
void main() { v_a = in_a; gl_Position = u_vp * vec4(in_pos, 1.0); }
"""

TRAIL_FS = """
#version 330
in float v_a;
uniform vec3 u_color;
out vec4 f_color;
void main() { f_color = vec4(u_color, v_a); }
"""

# The work surface (a wall facing −X): one quad, lit like the figure (key light, sky/ground
# ambient; the normal is constant, so the lit colour comes in as a uniform), darker toward its foot
# where it meets the floor, faint panel seams. The occlusion of the tool and hands near it (the
# wall's analogue of the floor's contact shadow): analytic sphere occlusion, Σ (r/d)² · cos from up
# to 24 spheres, into a small map over their footprint, then multiplied on by a quad over it.
WALL_VS = """
#version 330
in vec3 in_pos;
uniform mat4 u_vp;
out vec3 v_p;
void main() { v_p = in_pos; gl_Position = u_vp * vec4(in_pos, 1.0); }
"""

WALL_FS = """
#version 330
in vec3 v_p;
uniform vec3 u_lit; uniform int u_mode; uniform vec3 u_eye; uniform vec3 u_fog;
out vec4 f_color;
""" + GAMMA_GLSL + """
void main() {
    if (u_mode == 1) { f_color = vec4(0.0, 0.0, 0.0, 1.0); return; }
    vec3 c = u_lit * (1.0 - 0.30 * exp(-v_p.z / 0.06));            // where the wall meets the floor
    vec2 g = vec2(v_p.y, v_p.z) / 0.6;
    vec2 e = abs(fract(g + 0.5) - 0.5) / max(fwidth(g), 1e-5);
    c *= 1.0 - 0.05 * (1.0 - min(min(e.x, e.y), 1.0));             // faint panel seams every 0.6 m
    c = mix(c, u_fog, smoothstep(6.0, 20.0, length(v_p.xy - u_eye.xy)));
    f_color = vec4(to_display(c), 1.0);
}
"""

WALL_AO_MAP_VS = """
#version 330
in vec2 in_xy;
uniform vec4 u_rect; uniform float u_x;             // the footprint (y0, z0, width, height) on the wall
out vec3 v_p;
void main() { v_p = vec3(u_x, u_rect.xy + (in_xy * 0.5 + 0.5) * u_rect.zw); gl_Position = vec4(in_xy, 0.0, 1.0); }
"""

WALL_SHADE_FS = """
#version 330
in vec3 v_p;
uniform sampler2D u_ao; uniform vec4 u_rect;
out vec4 f_color;
void main() {
    float k = texture(u_ao, (v_p.yz - u_rect.xy) / u_rect.zw).r;
    f_color = vec4(k, k, k, 1.0);
}
"""

WALL_AO_FS = """
#version 330
in vec3 v_p;
uniform vec4 u_occ[24]; uniform int u_n_occ; uniform vec3 u_normal;
out vec4 f_color;
void main() {
    float occ = 0.0;
    for (int k = 0; k < u_n_occ; k++) {
        vec3 d = u_occ[k].xyz - v_p;
        float d2 = max(dot(d, d), 1e-6);
        float r = u_occ[k].w;
        occ += r * r / d2 * max(dot(u_normal, d) * inversesqrt(d2), 0.0);
    }
    float ao = 1.0 - 0.6 * clamp(occ, 0.0, 1.0);
    f_color = vec4(vec3(sqrt(ao)), 1.0);                           // multiplied onto the display colour
}
"""

# Linear blend skinning (skinned.py): a vertex's world position is Σ w_k M_{j_k} p over its four
# joints, M_j = the joint's world transform × its inverse bind matrix, read from a float texture
# (4 texels per row: the matrix's columns; one row per joint), so any joint count fits.
SKINNED_VS = """
#version 330
in vec3 in_pos; in vec3 in_n; in vec2 in_uv; in vec4 in_j; in vec4 in_w;
uniform sampler2D u_joints; uniform mat4 u_vp;
out vec3 v_p; out vec3 v_n; out vec2 v_uv;
mat4 joint(float j) {
    int r = int(j + 0.5);
    return mat4(texelFetch(u_joints, ivec2(0, r), 0), texelFetch(u_joints, ivec2(1, r), 0),
                texelFetch(u_joints, ivec2(2, r), 0), texelFetch(u_joints, ivec2(3, r), 0));
}
void main() {
    mat4 m = in_w.x * joint(in_j.x) + in_w.y * joint(in_j.y) + in_w.z * joint(in_j.z) + in_w.w * joint(in_j.w);
    vec4 p = m * vec4(in_pos, 1.0);
    v_p = p.xyz;
    v_n = mat3(m) * in_n;               // rigid joints (uniform scale at most): no inverse transpose
    v_uv = in_uv;
    gl_Position = u_vp * p;
}
"""

# MToon approximated: the base colour (factor × sRGB texture, decoded by the sampler) lit by a
# two-tone ramp between it and its shade colour (MToon's shade colour factor times the base colour,
# as when the shade-multiply texture is the base one, VRoid's default; shading shift and toony
# width as its defaults suggest), the sky/ground ambient of LIT_FS, and a soft rim. Alpha
# mode MASK discards below the cutoff; BLEND parts are drawn last, blended.
TOON_FS = """
#version 330
in vec3 v_p; in vec3 v_n; in vec2 v_uv;
uniform sampler2D u_tex; uniform int u_has_tex; uniform vec4 u_color; uniform vec3 u_shade;
uniform float u_cutoff; uniform vec3 u_eye; uniform vec3 u_light; uniform int u_mode; uniform vec3 u_id;
out vec4 f_color;
""" + GAMMA_GLSL + """
void main() {
    vec4 base = u_color * (u_has_tex == 1 ? texture(u_tex, v_uv) : vec4(1.0));
    if (base.a < u_cutoff) discard;
    if (u_mode == 1) { f_color = vec4(u_id, 1.0); return; }            // flat id colours (tests)
    vec3 N = normalize(v_n);
    if (!gl_FrontFacing) N = -N;
    vec3 V = normalize(u_eye - v_p);
    float ramp = smoothstep(-0.05, 0.25, dot(N, u_light));
    vec3 lit = mix(base.rgb * u_shade, base.rgb, ramp) * vec3(1.0, 0.97, 0.92);
    vec3 sky = vec3(0.62, 0.70, 0.82), ground = vec3(0.34, 0.31, 0.28);
    vec3 amb = base.rgb * mix(ground, sky, 0.5 + 0.5 * N.z) * 0.35;
    float e = 1.0 - max(dot(N, V), 0.0);
    f_color = vec4(to_display(0.85 * lit + amb + 0.12 * e * e * e * sky), base.a);
}
"""
