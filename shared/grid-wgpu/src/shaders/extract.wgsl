// Extraction: the xy marginal with the total mass and Σ v·ln v, then the per-channel
// moments of the disc around each mode the host found on the marginal.

@group(0) @binding(0) var<uniform> g: Geom;
@group(0) @binding(1) var<storage, read> vol: array<f32>;
@group(0) @binding(2) var<storage, read_write> marg: array<f32>;
@group(0) @binding(3) var<storage, read_write> partials: array<f32>;
// [2] total mass, [3] Σ v·ln v.
@group(0) @binding(4) var<storage, read_write> state: array<f32>;
// [reach, ⌊r²⌋, modes, 0], then (cx, cy) per mode.
@group(0) @binding(5) var<storage, read> centres: array<u32>;
// [mode][channel][mass, Σdx, Σdy, Σdx², Σdx·dy, Σdy²].
@group(0) @binding(6) var<storage, read_write> moments: array<f32>;

var<workgroup> red2: array<vec2<f32>, WG>;
var<workgroup> red6: array<array<f32, 6>, WG>;

// `workgroup_sum` of two values at once.
fn workgroup_sum2(li: u32, v: vec2<f32>) -> vec2<f32> {
    red2[li] = v;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s = s >> 1u) {
        if li < s {
            red2[li] = red2[li] + red2[li + s];
        }
        workgroupBarrier();
    }
    let total = red2[0];
    workgroupBarrier();
    return total;
}

// ln x to about 1e-7, branch-free: the CPU reference's `ln_fast`, operation for operation.
fn ln_fast(x: f32) -> f32 {
    let bits = bitcast<u32>(x);
    var e = i32((bits >> 23u) & 0xffu) - 127;
    var m = bitcast<f32>((bits & 0x007fffffu) | 0x3f800000u);
    let big = m > SQRT_2;
    m = select(m, m * 0.5, big);
    e += select(0, 1, big);
    let t = (m - 1.0) / (m + 1.0);
    let t2 = t * t;
    let series = t * (2.0 + t2 * (C3 + t2 * (C5 + t2 * (C7 + t2 * C9))));
    return f32(e) * LN_2 + series;
}

@compute @workgroup_size(64, 4, 1)
fn marginal(
    @builtin(global_invocation_id) id: vec3<u32>,
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    var m = 0.0;
    var e = 0.0;
    if id.x < g.nx && id.y < g.ny {
        let j = id.y * g.nx + id.x;
        for (var c = 0u; c < g.ntheta; c++) {
            let v = vol[c * g.plane + j];
            m += v;
            e += v * ln_fast(v);
        }
        marg[j] = m;
    }
    let w = wg.y * g.groups_x + wg.x;
    let s = workgroup_sum2(li, vec2<f32>(m, e));
    if li == 0u {
        partials[w] = s.x;
        partials[g.plane_partials + w] = s.y;
    }
}

@compute @workgroup_size(WG)
fn finish_marginal(@builtin(local_invocation_index) li: u32) {
    var sm = 0.0;
    var se = 0.0;
    for (var i = li; i < g.plane_partials; i += WG) {
        sm += partials[i];
        se += partials[g.plane_partials + i];
    }
    let t = workgroup_sum2(li, vec2<f32>(sm, se));
    if li == 0u {
        state[2] = t.x;
        state[3] = t.y;
    }
}

// One workgroup per (channel, mode): the disc's bounding square, WG cells at a time.
@compute @workgroup_size(WG)
fn disc_moments(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let c = wg.x;
    let mode = wg.y;
    let reach = i32(centres[0]);
    let r2 = centres[1];
    let cx = i32(centres[4u + 2u * mode]);
    let cy = i32(centres[5u + 2u * mode]);
    let side = u32(2 * reach + 1);
    var s = array<f32, 6>(0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for (var k = li; k < side * side; k += WG) {
        let dx = i32(k % side) - reach;
        let dy = i32(k / side) - reach;
        let x = cx + dx;
        let y = cy + dy;
        if u32(dx * dx + dy * dy) <= r2 && x >= 0 && y >= 0 && x < i32(g.nx) && y < i32(g.ny) {
            let v = vol[c * g.plane + u32(y) * g.nx + u32(x)];
            let fx = f32(dx);
            let fy = f32(dy);
            s[0] += v;
            s[1] += v * fx;
            s[2] += v * fy;
            s[3] += v * fx * fx;
            s[4] += v * fx * fy;
            s[5] += v * fy * fy;
        }
    }
    // All six sums in one tree: a sixth of the barriers of six trees.
    red6[li] = s;
    workgroupBarrier();
    for (var h = WG / 2u; h > 0u; h = h >> 1u) {
        if li < h {
            for (var i = 0u; i < 6u; i++) {
                red6[li][i] = red6[li][i] + red6[li + h][i];
            }
        }
        workgroupBarrier();
    }
    if li == 0u {
        let base = (mode * g.ntheta + c) * 6u;
        for (var i = 0u; i < 6u; i++) {
            moments[base + i] = red6[0][i];
        }
    }
}
