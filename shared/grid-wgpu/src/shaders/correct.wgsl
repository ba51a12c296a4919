// The sensor update: multiply every θ plane by the likelihood (with the pending
// normalisation folded in), sum the product on the GPU, and keep 1 / sum as the next
// pending normalisation. Also the flush after a load.

@group(0) @binding(0) var<uniform> g: Geom;
@group(0) @binding(1) var<storage, read_write> vol: array<f32>;
@group(0) @binding(2) var<storage, read> lik: array<f32>;
// [0] pending normalisation, [1] mass of the last product, [2..3] extraction's,
// [4] the share kept, [5] the uniform mass and [6] the mass per unit of likelihood above
// [7] (its floor) of the recovery's mix, for the next product.
@group(0) @binding(3) var<storage, read_write> state: array<f32>;
@group(0) @binding(4) var<storage, read_write> partials: array<f32>;

// One invocation per xy cell, all θ channels: the likelihood is read once, and the
// workgroup reduction (the costly part) runs once per Θ·256 cells.
@compute @workgroup_size(64, 4, 1)
fn multiply(
    @builtin(global_invocation_id) id: vec3<u32>,
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    var sum = 0.0;
    if id.x < g.nx && id.y < g.ny {
        let j = id.y * g.nx + id.x;
        let l = lik[j];
        let scale = state[0];
        let keep = state[4];
        let add = state[5] + state[6] * max(l - state[7], 0.0);
        for (var c = 0u; c < g.ntheta; c++) {
            let k = c * g.plane + j;
            let v = flush(vol[k] * l * scale * keep + add * l);
            vol[k] = v;
            sum += v;
        }
    }
    let s = workgroup_sum(li, sum);
    if li == 0u {
        partials[wg.y * g.groups_x + wg.x] = s;
    }
}

// One workgroup: the partial sums → the mass, and the normalisation for the next pass.
@compute @workgroup_size(WG)
fn finish_mass(@builtin(local_invocation_index) li: u32) {
    var s = 0.0;
    for (var i = li; i < g.plane_partials; i += WG) {
        s += partials[i];
    }
    let m = workgroup_sum(li, s);
    if li == 0u {
        state[1] = m;
        if is_finite(m) && m > 0.0 {
            state[0] = 1.0 / m;
        }
    }
}

@compute @workgroup_size(64, 4, 1)
fn flush_volume(@builtin(global_invocation_id) id: vec3<u32>) {
    if id.x < g.nx && id.y < g.ny {
        let k = id.z * g.plane + id.y * g.nx + id.x;
        vol[k] = flush(vol[k]);
    }
}
