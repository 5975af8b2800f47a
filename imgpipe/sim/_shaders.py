"""GLSL sources of the twin's renderer (OpenGL 3.3 core; see imgpipe/sim/_render.py)."""

# Part-frame vertices -> OpenCV camera frame (T) -> image px (K) -> clip space. Image row v is
# drawn at GL row v, so a read-back buffer is already top row first (the flip of handedness
# does not matter: nothing is culled).
VERTEX = """
#version 330
uniform mat4 T;
uniform vec4 Kp;      // fx, fy, cx, cy (px)
uniform vec2 size;    // w, h (px)
uniform vec2 nf;      // near, far (mm)
in vec3 in_pos;
in vec3 in_mat;       // the design's point (grain and defects sit on the material)
in vec3 in_nrm;
in float in_near;     // 1: a defect reaches this triangle
out vec3 v_part;
out vec3 v_nrm;
out vec3 v_cam;
flat out float v_near;
void main() {
    v_near = in_near;
    vec4 pc = T * vec4(in_pos, 1.0);
    v_part = in_mat;
    v_nrm = in_nrm;
    v_cam = pc.xyz;
    float z = pc.z, n = nf.x, f = nf.y;
    gl_Position = vec4((2.0 * Kp.x * pc.x + (2.0 * Kp.z + 1.0) * z) / size.x - z,
                       (2.0 * Kp.y * pc.y + (2.0 * Kp.w + 1.0) * z) / size.y - z,
                       z * (f + n) / (f - n) - 2.0 * f * n / (f - n), z);
}
"""

# Defects, part frame: centre+kind, normal+cull radius, axis+length, (width|diameter, depth, id, 0).
_DEFECTS = """
#define MAX_DEFECTS 32
uniform int n_def;
uniform vec4 dc[MAX_DEFECTS];
uniform vec4 dn[MAX_DEFECTS];
uniform vec4 da[MAX_DEFECTS];
uniform vec4 ds[MAX_DEFECTS];
// Returns the defect id at p (0: none); bends the normal n and darkens the albedo.
float defects(vec3 p, inout vec3 n, inout float alb) {
    float id = 0.0;
    for (int i = 0; i < n_def; ++i) {
        vec3 d = p - dc[i].xyz;
        if (dot(d, d) > dn[i].w * dn[i].w) continue;
        vec3 N = dn[i].xyz;
        float h = dot(d, N);
        if (abs(h) > 0.6) continue;  // the far side of a thin wall
        vec3 q = d - h * N;
        vec3 A = da[i].xyz;
        vec3 B = cross(N, A);
        int kind = int(dc[i].w + 0.5);
        if (kind == 0) {  // scratch: a dark groove with glinting flanks
            float s = dot(q, A), t = dot(q, B), hw = 0.5 * ds[i].x;
            if (abs(s) <= 0.5 * da[i].w && abs(t) <= hw) {
                id = ds[i].z;
                alb *= 0.4;
                n = normalize(n + B * (t / hw) * 0.9);
            }
        } else {
            float R = 0.5 * ds[i].x, r = length(q);
            if (r <= R) {
                id = ds[i].z;
                vec3 rad = q / max(r, 1e-6);
                if (kind == 1) {  // pit: dark bowl
                    alb *= 0.25;
                    n = normalize(n - rad * (r / R) * 1.2);
                } else {  // dent: shallow, seen only in its shading
                    alb *= 0.9;
                    n = normalize(n - rad * sin(3.14159265 * r / R) * 0.5);
                }
            }
        }
    }
    return id;
}
"""

# Brushed / machined grain: four octaves of a tiling, mip-mapped 3-D noise in part coordinates
# (the mip levels band-limit it at any render size), each in its own rotated, stretched frame.
# Each octave mixes the design's grain (noise3, the same on every part) with the part's own
# (noise3i, another seed, the same frame: the finish's direction and statistics are the
# design's); the weights sqrt(1 - share), sqrt(share) keep the octave's variance.
_GRAIN = """
uniform sampler3D noise3;
uniform sampler3D noise3i;
uniform mat3 G[4];     // part frame -> octave texture coordinates (rotation and stretch folded in)
uniform vec3 goff[4];
uniform vec3 goffi[4];
uniform vec4 gamp;
uniform vec2 gmix;     // weights of the design's and the part's own grain
// An octave fades out as its texels shrink toward a pixel (no aliasing at any render size;
// cheaper than mip-mapping a 3-D texture on llvmpipe).
float octave(mat3 M, vec3 off, vec3 offi, float amp, vec3 p) {
    vec3 q = M * p + off;
    vec3 fw = fwidth(q);
    float px = max(fw.x, max(fw.y, fw.z)) * 64.0;  // texels per pixel
    float k = amp * clamp(2.5 - px, 0.0, 1.0);
    float g = gmix.x * texture(noise3, q).r;
    if (gmix.y > 0.0) g += gmix.y * texture(noise3i, q - off + offi).r;
    return k * g;
}
float grain(vec3 p) {
    return octave(G[0], goff[0], goffi[0], gamp.x, p) + octave(G[1], goff[1], goffi[1], gamp.y, p)
         + octave(G[2], goff[2], goffi[2], gamp.z, p) + octave(G[3], goff[3], goffi[3], gamp.w, p);
}
"""

# Colour pass: albedo x (tent Lambertian) + a specular lobe that saturates where the mirror
# direction points into the bright tent panel (the family-of-angles criterion). Values are in
# grey levels and may exceed 255 (a float target), so glare clips after blur and noise, as on a
# sensor. Alpha carries the defect id.
SHADE = """
#version 330
uniform mat3 R;        // camera <- part rotation
uniform vec3 Ldir;     // unit direction toward the bright panel's centre, camera frame
uniform vec2 Lcos;     // cos(panel half-angle), cos(half-angle + soft edge)
uniform vec4 mat;      // albedo (grey levels), diffuse share, ambient share, specular peak (grey levels)
uniform vec3 tint;     // RGB gains
in vec3 v_part;
in vec3 v_nrm;
in vec3 v_cam;
flat in float v_near;
layout(location = 0) out vec4 colour;
""" + _GRAIN + _DEFECTS + """
void main() {
    float alb = mat.x * (1.0 + grain(v_part));
    vec3 n = normalize(v_nrm);
    float id = v_near > 0.5 ? defects(v_part, n, alb) : 0.0;
    vec3 nc = normalize(R * n);
    vec3 v = normalize(-v_cam);
    if (dot(nc, v) < 0.0) nc = -nc;
    vec3 r = reflect(-v, nc);
    float c = dot(r, Ldir);
    float diff = mat.z + mat.y * max(dot(nc, v), 0.0) + (1.0 - mat.y - mat.z) * max(dot(nc, Ldir), 0.0);
    float spec = mat.w * smoothstep(Lcos.y, Lcos.x, c) + 0.15 * mat.x * pow(max(c, 0.0), 12.0);
    colour = vec4(tint * (alb * diff + spec), id);
}
"""

# Geometry pass (truth and tests): the design's part-frame point (the material point the pixel
# shows; on a part with its own form, the surface is off it by the form's offset) and the
# optical-axis depth of the part's actual surface; part-frame normal and defect id. Background stays 0.
GEOMETRY = """
#version 330
in vec3 v_part;
in vec3 v_nrm;
in vec3 v_cam;
flat in float v_near;
layout(location = 0) out vec4 point_depth;
layout(location = 1) out vec4 normal_id;
layout(location = 2) out vec4 face;   // the triangle's index in the mesh's faces + 1 (0: background)
""" + _DEFECTS + """
void main() {
    vec3 n = normalize(v_nrm);
    float alb = 1.0;
    vec3 n0 = n;
    float id = v_near > 0.5 ? defects(v_part, n, alb) : 0.0;
    point_depth = vec4(v_part, v_cam.z);
    normal_id = vec4(n0, id);
    face = vec4(float(gl_PrimitiveID + 1), 0.0, 0.0, 0.0);
}
"""

FULLSCREEN = """
#version 330
void main() {
    vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
"""

# Post pass: thin-lens depth-of-field blur from each pixel's depth (one trilinear mip-map tap), ISO noise
# (signal-dependent Gaussian from a tiling noise texture at a seeded offset: same seed, same bytes),
# clipping to 8 bit. Writes BGR order into RGB so the read-back is OpenCV's BGR; the defect id
# goes to a second target.
POST = """
#version 330
uniform sampler2D col;
uniform sampler2D dep;
uniform vec2 size;
uniform vec2 nf;
uniform vec4 dof;      // k = fx f / (N (s - f)) px, focus s mm, diffraction sigma px, 1 = on
uniform vec3 bg;       // background grey levels (RGB of the target)
uniform sampler2D gauss;  // tiling N(0, 1) noise, RGBA8: 128 + 32 g
uniform ivec2 noff;
uniform vec2 noise;    // variance = noise.x + noise.y * signal (grey levels^2)
layout(location = 0) out vec4 o;
layout(location = 1) out float lab;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    float d = texelFetch(dep, p, 0).r;
    vec4 c0 = texelFetch(col, p, 0);
    vec3 c;
    if (d >= 1.0) {
        c = bg;
    } else if (dof.w < 0.5) {
        c = c0.rgb;
    } else {
        float zn = d * 2.0 - 1.0;
        float z = 2.0 * nf.x * nf.y / (nf.y + nf.x - zn * (nf.y - nf.x));
        float coc = dof.x * abs(z - dof.y) / z;              // blur-disc diameter, px
        float s = sqrt(dof.z * dof.z + coc * coc / 16.0);    // disc sigma = diameter / 4
        if (s < 0.35) {
            c = c0.rgb;
        } else {
            float lod = log2(2.0 * s);  // box 2^L + bilinear: sigma ~ 0.5 * 2^L
            c = textureLod(col, (vec2(p) + 0.5) / size, lod).rgb;
        }
    }
    if (noise.x > 0.0 || noise.y > 0.0) {
        ivec2 ts = textureSize(gauss, 0);
        vec3 g = (texelFetch(gauss, (p + noff) % ts, 0).rgb * 255.0 - 128.0) / 32.0;
        c += g * sqrt(noise.x + noise.y * max(c, vec3(0.0)));
    }
    c = clamp(c, 0.0, 255.0) / 255.0;
    o = vec4(c.b, c.g, c.r, 1.0);
    lab = c0.a / 255.0;
}
"""
