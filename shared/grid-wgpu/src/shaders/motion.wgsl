// The motion update: per-channel shift + blur along x (with the pending normalisation
// folded in), then along y, then shift + circular blur across channels. Same tap order and
// fused multiply-adds as the CPU's separable form; `dense` is the paper's single stacked
// convolution, the reference.

@group(0) @binding(0) var<uniform> g: Geom;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;
// [shift_θ, taps offset θ, taps θ, 0], then per channel
// [shift_x, shift_y, offset x, taps x, offset y, taps y].
@group(0) @binding(3) var<storage, read> head: array<i32>;
@group(0) @binding(4) var<storage, read> taps: array<f32>;
// [0] is the pending normalisation factor.
@group(0) @binding(5) var<storage, read_write> state: array<f32>;
// Dense form only: [R_θ, R_y, R_x, 0] and the stacked kernel [Θ][K_θ][K_y][K_x].
@group(0) @binding(6) var<storage, read> dense_head: array<i32>;
@group(0) @binding(7) var<storage, read> weights: array<f32>;

// dst(c, y, x) = Σ_i taps_x[c][i] · scale · src(c, y, x − shift_x[c] − (i − r)).
@compute @workgroup_size(64, 4, 1)
fn blur_x(@builtin(global_invocation_id) id: vec3<u32>) {
    if id.x >= g.nx || id.y >= g.ny {
        return;
    }
    let h = 4u + 6u * id.z;
    let shift = head[h];
    let off = u32(head[h + 2u]);
    let len = head[h + 3u];
    let r = len / 2;
    let scale = state[0];
    let row = (id.z * g.ny + id.y) * g.nx;
    var acc = 0.0;
    for (var i = 0; i < len; i++) {
        let xs = i32(id.x) - (shift + i - r);
        if xs >= 0 && xs < i32(g.nx) {
            acc = fma(taps[off + u32(i)] * scale, src[row + u32(xs)], acc);
        }
    }
    dst[row + id.x] = acc;
}

@compute @workgroup_size(64, 4, 1)
fn blur_y(@builtin(global_invocation_id) id: vec3<u32>) {
    if id.x >= g.nx || id.y >= g.ny {
        return;
    }
    let h = 4u + 6u * id.z;
    let shift = head[h + 1u];
    let off = u32(head[h + 4u]);
    let len = head[h + 5u];
    let r = len / 2;
    let base = id.z * g.plane + id.x;
    var acc = 0.0;
    for (var i = 0; i < len; i++) {
        let ys = i32(id.y) - (shift + i - r);
        if ys >= 0 && ys < i32(g.ny) {
            acc = fma(taps[off + u32(i)], src[base + u32(ys) * g.nx], acc);
        }
    }
    dst[base + id.y * g.nx] = acc;
}

// Circular in θ; the host passes shift_θ already reduced to [0, Θ).
@compute @workgroup_size(64, 4, 1)
fn blur_theta(@builtin(global_invocation_id) id: vec3<u32>) {
    if id.x >= g.nx || id.y >= g.ny {
        return;
    }
    let n = i32(g.ntheta);
    let shift = head[0];
    let off = u32(head[1]);
    let len = head[2];
    let r = len / 2;
    let j = id.y * g.nx + id.x;
    var acc = 0.0;
    for (var i = 0; i < len; i++) {
        let cs = ((i32(id.z) - shift - (i - r)) % n + n) % n;
        acc = fma(taps[off + u32(i)], src[u32(cs) * g.plane + j], acc);
    }
    dst[id.z * g.plane + j] = flush(acc);
}

// After a motion pass the stored values are the belief (up to lost border mass).
@compute @workgroup_size(1)
fn reset_scale() {
    state[0] = 1.0;
}

// The paper's form, gathered: every source channel and kernel cell that lands on this
// output cell. Θ·K_θ·K_y·K_x work per cell: small sizes only.
@compute @workgroup_size(64, 4, 1)
fn dense(@builtin(global_invocation_id) id: vec3<u32>) {
    if id.x >= g.nx || id.y >= g.ny {
        return;
    }
    let n = i32(g.ntheta);
    let rt = dense_head[0];
    let ry = dense_head[1];
    let rx = dense_head[2];
    let kt = 2 * rt + 1;
    let ky = 2 * ry + 1;
    let kx = 2 * rx + 1;
    let c_out = i32(id.z);
    var acc = 0.0;
    for (var cs = 0; cs < n; cs++) {
        for (var a = 0; a < kt; a++) {
            if ((cs + a - rt) % n + n) % n != c_out {
                continue;
            }
            let kbase = (cs * kt + a) * ky * kx;
            for (var b = 0; b < ky; b++) {
                let ys = i32(id.y) - (b - ry);
                if ys < 0 || ys >= i32(g.ny) {
                    continue;
                }
                for (var d = 0; d < kx; d++) {
                    let xs = i32(id.x) - (d - rx);
                    if xs < 0 || xs >= i32(g.nx) {
                        continue;
                    }
                    let w = weights[u32(kbase + b * kx + d)];
                    acc = fma(w, src[u32(cs) * g.plane + u32(ys) * g.nx + u32(xs)], acc);
                }
            }
        }
    }
    dst[id.z * g.plane + id.y * g.nx + id.x] = flush(acc * state[0]);
}
