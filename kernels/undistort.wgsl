// Undistort one frame: the WGSL (WebGPU) kernel of the Vulkan backend (zoomcorr.host.backends.vulkan).
//
// The same per-pixel computation as undistort_portable.cl, its maths mirrored
// from division.h (read it for the derivation): the undistorted point an output
// pixel shows (x_u = x0 + sx X, y_u = y0 + sy Y), its source x_d = x_u + t (x_u - c)
// by the inverse radial map (closed form when k2 = 0, else the radial table read
// linearly and one Newton step), the bilinear sample there, the fill outside the
// frame, integers rounded to nearest (ties to even) and saturated. The NumPy twin
// is zoomcorr.host.reference.undistort_reference.
//
// WGSL storage buffers hold 32-bit words, so one invocation writes one word of
// the output: 4 uint8 values, 2 uint16 values or 1 float32 (the values of a word
// may belong to two pixels; each is computed in full). The host prepends the
// constants CN (channels), KIND (0 uint8, 1 uint16, 2 float32) and RADIAL_N.

// struct Params (the per-frame block: an integer header, the frame's scalars in the
// order of FRAME_PARAMS, the fill) is prepended by the host as well, generated from
// the list the OpenCL kernels take (zoomcorr.host.backends.vulkan.params_struct).

@group(0) @binding(0) var<storage, read> src: array<u32>;
@group(0) @binding(1) var<storage, read_write> dst: array<u32>;
@group(0) @binding(2) var<storage, read> radial: array<f32>;
@group(0) @binding(3) var<uniform> p: Params;

const PER_WORD: u32 = select(select(1u, 2u, KIND == 1u), 4u, KIND == 0u);
const BITS: u32 = 32u / PER_WORD;
const VMAX: f32 = select(65535.0, 255.0, KIND == 0u);
const MASK: u32 = select(select(0xffffffffu, 0xffffu, KIND == 1u), 0xffu, KIND == 0u);

// The displacement t of division.h's inverse_displacement(); -2 where there is no source.
fn inverse_displacement(ru2: f32) -> f32 {
    if (p.k2 == 0.0) {
        let q = 4.0 * p.k1 * ru2;
        let disc = 1.0 - q;
        let root = 1.0 + sqrt(max(disc, 0.0));
        return select(-2.0, q / (root * root), disc >= 0.0);
    }
    let pos = ru2 * p.ru2_scale;
    if (!(pos <= f32(RADIAL_N - 1u))) {
        return -2.0;
    }
    let i = min(u32(pos), RADIAL_N - 2u);
    let fr = pos - f32(i);
    let t = radial[i] + fr * (radial[i + 1u] - radial[i]);
    let a = p.k1 * ru2;
    let b = p.k2 * ru2 * ru2;
    let s2 = (1.0 + t) * (1.0 + t);
    return t - (t - a * s2 - b * (s2 * s2)) / (1.0 - 2.0 * a * (1.0 + t) - 4.0 * b * (s2 * (1.0 + t)));
}

// Value `index` (in frame order: rows, pixels, channels) of the source frame.
fn source_value(index: u32) -> f32 {
    let word = src[index / PER_WORD];
    if (KIND == 2u) {
        return bitcast<f32>(word);
    }
    let shift = (index % PER_WORD) * BITS;
    return f32((word >> shift) & MASK);
}

// Neighbour (x, y)'s channel c, or the fill outside the frame.
fn neighbour(x: i32, y: i32, c: u32, fc: f32) -> f32 {
    if (x < 0 || y < 0 || x >= i32(p.src_w) || y >= i32(p.src_h)) {
        return fc;
    }
    return source_value((u32(y) * p.src_w + u32(x)) * CN + c);
}

// Where output pixel `pixel` samples the source: the top-left neighbour and the four bilinear weights.
struct Sample {
    valid: bool,
    ix: i32,
    iy: i32,
    w: vec4<f32>,
}

fn sample_of(pixel: u32) -> Sample {
    let X = pixel % p.dst_w;
    let Y = pixel / p.dst_w;
    let xu = p.x0 + p.sx * f32(X);
    let yu = p.y0 + p.sy * f32(Y);
    let dx = xu - p.xc;
    let dy = yu - p.yc;
    let t = inverse_displacement(dx * dx + dy * dy);
    let xd = xu + t * dx;
    let yd = yu + t * dy;
    let valid = t > -1.0 && xd > -1.0 && yd > -1.0 && xd < f32(p.src_w) && yd < f32(p.src_h);
    let fx = floor(xd);
    let fy = floor(yd);
    let ax = xd - fx;
    let ay = yd - fy;
    let w = vec4<f32>((1.0 - ax) * (1.0 - ay), ax * (1.0 - ay), (1.0 - ax) * ay, ax * ay);
    return Sample(valid, i32(fx), i32(fy), w);
}

// Channel c of a pixel sampled at s.
fn channel_value(s: Sample, c: u32) -> f32 {
    let fc = p.fill[c];
    if (!s.valid) {
        return fc;
    }
    return s.w.x * neighbour(s.ix, s.iy, c, fc) + s.w.y * neighbour(s.ix + 1, s.iy, c, fc)
         + s.w.z * neighbour(s.ix, s.iy + 1, c, fc) + s.w.w * neighbour(s.ix + 1, s.iy + 1, c, fc);
}

@compute @workgroup_size(64)
fn undistort(@builtin(global_invocation_id) gid: vec3<u32>) {
    let word = gid.x + gid.y * p.groups_x * 64u;
    let first = word * PER_WORD;
    if (first >= p.n_values) {
        return;
    }
    if (KIND == 2u) {
        dst[word] = bitcast<u32>(channel_value(sample_of(first / CN), first % CN));
        return;
    }
    // the values of a word belong to one or two pixels: each pixel's sample is computed once
    var pixel = first / CN;
    var s = sample_of(pixel);
    var packed = 0u;
    for (var k = 0u; k < PER_WORD; k = k + 1u) {
        let index = first + k;
        if (index < p.n_values) {
            if (index / CN != pixel) {
                pixel = index / CN;
                s = sample_of(pixel);
            }
            // round to nearest, ties to even (WGSL's round), then saturate
            let v = u32(clamp(round(channel_value(s, index % CN)), 0.0, VMAX));
            packed = packed | (v << (k * BITS));
        }
    }
    dst[word] = packed;
}
