// Shared by every kernel. The host prepends the constants FLUSH_BELOW, SQRT_2, LN_2 and
// the reduction width WG (= 256) so that they equal the CPU reference's bit for bit.

// Grid sizes and dispatch shape, written once.
struct Geom {
    nx: u32,
    ny: u32,
    ntheta: u32,
    plane: u32,
    // Workgroups of the 64 × 4 volume kernels along x and y.
    groups_x: u32,
    groups_y: u32,
    // Partial sums written by the plane-wide kernels (multiply, marginal): one per
    // workgroup, groups_x · groups_y.
    plane_partials: u32,
    _pad: u32,
}

// Belief values below FLUSH_BELOW are stored as zero, as on the CPU.
fn flush(v: f32) -> f32 {
    return select(v, 0.0, v < FLUSH_BELOW);
}

// WGSL has no isinf/isnan, and compilers may assume neither occurs: test the exponent.
fn is_finite(v: f32) -> bool {
    return (bitcast<u32>(v) & 0x7f800000u) != 0x7f800000u;
}

var<workgroup> red: array<f32, WG>;

// Tree sum over the workgroup of `v` (one value per invocation, WG invocations). Must be
// called from uniform control flow; every invocation gets the sum.
fn workgroup_sum(li: u32, v: f32) -> f32 {
    red[li] = v;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s = s >> 1u) {
        if li < s {
            red[li] = red[li] + red[li + s];
        }
        workgroupBarrier();
    }
    let total = red[0];
    workgroupBarrier();
    return total;
}
