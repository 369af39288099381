// The ray caster: one invocation per pixel, workgroups of 8×8, appended to pool.wgsl (bind group
// 0: page table and pool). The host side, and what each buffer holds, is crates/gpu/src/render.rs.
//
// It follows the CPU ray caster (crates/render/src/raycast.rs) step by step: the same pixel
// rays, the same clip to the voxel-centre box, samples on the global lattice t = i·dt, the cut's
// cells → node → chain of bricks, the seam blend over λ, DVR's longer stride in coarser bricks
// with the opacity corrected for the lattice steps a sample stands for, pre-integration, 2D
// tables, Blinn–Phong from central differences, MIP/MinIP/average through the transfer
// function's colour of the projected value, iso by the first crossing and bisection, ERT at
// α ≥ 1 − ε.
//
// Rays resume: a ray that needs a brick the pool does not hold (its page entry says not
// resident) marks the node in `req`, saves its state at that sample and stops; the next pass
// (after the host uploaded what was asked for) continues from there. Nothing of a sample is
// composited before all of its bricks were found, so a ray cast over many passes takes exactly
// the samples of a ray cast in one.

struct Params {
    eye: vec4<f32>,        // w: half the image height on the plane at distance 1 (or in world units)
    fwd: vec4<f32>,        // w: dt, world units between lattice samples
    right: vec4<f32>,      // w: ERT ε (0: off)
    up: vec4<f32>,         // w: isovalue
    bmin: vec4<f32>,       // the volume's voxel-centre box; w: min_gradient
    bmax: vec4<f32>,       // w: seam band half-width in level-m voxels
    gorigin: vec4<f32>,    // grid origin; w: brick edge B
    spacing: vec4<f32>,    // grid spacing; w: 1 for an orthographic camera
    background: vec4<f32>,
    shading: vec4<f32>,    // ambient, diffuse, specular, shininess
    top: vec4<f32>,        // dims − 1 of level m (where positions clamp); w: 1 on a frame's first pass
    size: vec4<u32>,       // width, height, macro-cells per slot axis, cell words per slot
    grid: vec4<u32>,       // cells per axis, m (the finest level drawn)
    counts: vec4<u32>,     // levels, strides, transfer-function points, nodes
    offs: vec4<u32>,       // word offsets in `plan`: cells, nodes, chain entries, bands
    offs2: vec4<u32>,      // neighbours (in `plan`), tf points (in `tabs`), pre-integration n, 2D nv
    offs3: vec4<u32>,      // 2D ng, 3, 2 (loop bounds the compiler cannot unroll), empty-space skipping
    levels: array<vec4<f32>, 16>,     // per level: dims − 1, and 2^l
    strides: array<vec4<f32>, 16>,    // per stride j: table's first value, entries per unit, step ratio, has a table
    stride_off: array<vec4<u32>, 16>, // per stride: 1D table, 2D table, pre-integrated table offsets in `tabs`
    t2d: array<vec4<f32>, 16>,        // per stride: value range, gradient range of its 2D table
    preint: array<vec4<f32>, 16>,     // per stride: value range of its pre-integrated table
}

struct RayState {
    acc: vec4<f32>,    // premultiplied rgb, opacity
    proj: vec4<f32>,   // max, min, sum, count
    pend: vec4<f32>,   // pre-integration's open segment: value, lattice steps, stride log, open
    pend_g: vec4<f32>, // its gradient
    hit: vec4<f32>,    // iso: the crossing's bracket a, b; the previous sample's t
    ctl: vec4<u32>,    // next lattice index, last lattice index, flags, 0
}

@group(1) @binding(0) var<uniform> P: Params;
@group(1) @binding(1) var<storage, read> tabs: array<vec4<f32>>;
@group(1) @binding(2) var<storage, read> plan: array<u32>;
@group(1) @binding(3) var<storage, read_write> states: array<RayState>;
@group(1) @binding(4) var<storage, read_write> out_px: array<vec4<f32>>;
@group(1) @binding(5) var<storage, read_write> req: array<atomic<u32>>;
// Per pool slot, its brick's macro-cells (crates/gpu/src/skip.rs): skip distances, then ranges.
@group(1) @binding(6) var<storage, read> cells: array<u32>;

const NONE: u32 = 0xffffffffu;
const MODE_DVR: u32 = 0u;
const MODE_MIP: u32 = 1u;
const MODE_MINIP: u32 = 2u;
const MODE_AVG: u32 = 3u;
const MODE_ISO: u32 = 4u;
const S_STARTED: u32 = 1u;
const S_DONE: u32 = 2u;
const S_PREV: u32 = 4u;
const S_PREV_IN: u32 = 8u;
const S_REFINE: u32 = 16u;
const N_VISIBLE: u32 = 1u;
const N_STANDIN: u32 = 2u;
const CHAIN_WORDS: u32 = 5u;
const NB_WORDS: u32 = 7u;
const TABLE: u32 = 4096u;

var<private> st: RayState;
// Set by any sample whose brick is not resident (the sample, and the ray, must wait).
var<private> missing: bool;
var<private> taken: u32;
var<private> view: vec3<f32>;
var<private> o0: vec3<f32>;
var<private> d0: vec3<f32>;

// The frame's mode and options, fixed per pipeline (override constants): each combination is
// its own shader, so a frame runs only its own code.
override MODE: u32 = 0u;
override SHADE: bool = false;
override PREINT: bool = false;
override T2D: bool = false;
// Every stride has its 1D table (no evaluation of the function's points per sample).
override TABLES: bool = false;
fn is_nan(v: f32) -> bool { return !(v == v); }

fn powi(x: f32, n: u32) -> f32 {
    var r = 1.0;
    var b = x;
    var e = n;
    loop {
        if (e == 0u) { break; }
        if ((e & 1u) != 0u) { r *= b; }
        b *= b;
        e = e >> 1u;
    }
    return r;
}

// ---- transfer functions -------------------------------------------------------------------

fn tf_eval(v: f32) -> vec4<f32> {
    let n = P.counts.z;
    let o = P.offs2.y;
    if (is_nan(v)) { return vec4<f32>(0.0); }
    var i = 0u;
    loop {
        if (i >= n || tabs[o + 2u * i].x > v) { break; }
        i++;
    }
    if (i == 0u) { return tabs[o + 1u]; }
    if (i == n) { return tabs[o + 2u * (n - 1u) + 1u]; }
    let a = tabs[o + 2u * (i - 1u)].x;
    let b = tabs[o + 2u * i].x;
    let ca = tabs[o + 2u * (i - 1u) + 1u];
    let cb = tabs[o + 2u * i + 1u];
    return ca + (cb - ca) * ((v - a) / (b - a));
}

fn correct_opacity(a0: f32, ratio: f32) -> f32 {
    let a = clamp(a0, 0.0, 1.0);
    if (ratio == 1.0 || a == 0.0) { return a; }
    return clamp(1.0 - exp(ratio * log(1.0 - a)), 0.0, 1.0);
}

// Straight colour and step opacity of `v` for stride j, as Classifier::classify.
fn classify1(j: u32, v: f32) -> vec4<f32> {
    if (is_nan(v)) { return vec4<f32>(0.0); }
    let sm = P.strides[j];
    if (!TABLES && sm.w == 0.0) {
        let c = tf_eval(v);
        return vec4<f32>(c.rgb, correct_opacity(c.a, sm.z));
    }
    let x = clamp((v - sm.x) * sm.y, 0.0, f32(TABLE - 1u));
    let i = min(u32(x), TABLE - 2u);
    let t = x - f32(i);
    let base = P.stride_off[j].x;
    let a = tabs[base + i];
    let b = tabs[base + i + 1u];
    return a + (b - a) * t;
}

fn table_pos(x: f32, lo: f32, hi: f32, n: u32) -> vec2<f32> {
    let t = clamp((x - lo) / (hi - lo) * f32(n - 1u), 0.0, f32(n - 1u));
    let i = min(u32(t), n - 2u);
    return vec2<f32>(f32(i), t - f32(i));
}

// Table2D::lookup of stride j's table (transparent where there is none).
fn classify2(j: u32, v: f32, g: f32) -> vec4<f32> {
    let off = P.stride_off[j].y;
    if (off == NONE || is_nan(v) || is_nan(g)) { return vec4<f32>(0.0); }
    let nv = P.offs2.w;
    let ng = P.offs3.x;
    let r = P.t2d[j];
    let pv = table_pos(v, r.x, r.y, nv);
    let pg = table_pos(g, r.z, r.w, ng);
    let i = u32(pv.x);
    let k = u32(pg.x);
    let a = tabs[off + k * nv + i];
    let b = tabs[off + k * nv + i + 1u];
    let c = tabs[off + (k + 1u) * nv + i];
    let d = tabs[off + (k + 1u) * nv + i + 1u];
    let lo = a + (b - a) * pv.y;
    let hi = c + (d - c) * pv.y;
    return lo + (hi - lo) * pg.y;
}

// PreIntegrated::lookup_straight of stride j's table.
fn preint_lookup(j: u32, sf: f32, sb: f32) -> vec4<f32> {
    let off = P.stride_off[j].z;
    let n = P.offs2.z;
    let r = P.preint[j];
    let pf = table_pos(sf, r.x, r.y, n);
    let pb = table_pos(sb, r.x, r.y, n);
    let i = u32(pf.x);
    let k = u32(pb.x);
    let a = tabs[off + i * n + k];
    let b = tabs[off + i * n + k + 1u];
    let c = tabs[off + (i + 1u) * n + k];
    let d = tabs[off + (i + 1u) * n + k + 1u];
    let near = a + (b - a) * pb.y;
    let far = c + (d - c) * pb.y;
    let q = near + (far - near) * pf.y;
    if (!(q.a > 0.0)) { return vec4<f32>(0.0); }
    return vec4<f32>(min(q.rgb / q.a, vec3<f32>(1.0)), q.a);
}

fn shade(c: vec3<f32>, g: vec3<f32>) -> vec3<f32> {
    let len = length(g);
    if (!(len > P.bmin.w)) { return c; }
    let ndv = min(abs(dot(g, view) / len), 1.0);
    let k = P.shading.x + P.shading.y * ndv;
    let e = P.shading.w;
    // pow, not the CPU's powi for whole exponents: a loop would run for every SIMD lane on a
    // software adapter; the two differ by a few ulps.
    let s = select(pow(max(ndv, 1e-30), e), 1.0, e == 0.0);
    return min(c * k + vec3<f32>(P.shading.z * s), vec3<f32>(1.0));
}

fn acc_add(rgb: vec3<f32>, a: f32) {
    let w = (1.0 - st.acc.a) * a;
    st.acc = vec4<f32>(st.acc.rgb + w * rgb, st.acc.a + w);
}

fn saturated() -> bool {
    return P.right.w > 0.0 && st.acc.a >= 1.0 - P.right.w;
}

// ---- the cut: cells, nodes, chains, bands ---------------------------------------------------

fn level_pos(l: u32, p0: vec3<f32>) -> vec3<f32> {
    let s = P.levels[l].w;
    return (p0 - vec3<f32>((s - 1.0) * 0.5)) / s;
}

fn cell_index(qm: vec3<f32>) -> u32 {
    let c = min(vec3<u32>(qm / P.gorigin.w), P.grid.xyz - vec3<u32>(1u));
    return (c.z * P.grid.y + c.y) * P.grid.x + c.x;
}

fn cell_node(c: u32) -> u32 { return plan[P.offs.x + 2u * c]; }
fn cell_band(c: u32) -> u32 { return plan[P.offs.x + 2u * c + 1u]; }
fn node_flags(n: u32) -> u32 { return plan[P.offs.y + 4u * n]; }
fn node_chain(n: u32) -> u32 { return plan[P.offs.y + 4u * n + 1u]; }
fn node_len(n: u32) -> u32 { return plan[P.offs.y + 4u * n + 2u]; }
fn ch_level(e: u32) -> u32 { return plan[P.offs.z + CHAIN_WORDS * e]; }
fn ch_origin(e: u32) -> vec3<f32> {
    let b = P.offs.z + CHAIN_WORDS * e;
    return vec3<f32>(bitcast<f32>(plan[b + 2u]), bitcast<f32>(plan[b + 3u]), bitcast<f32>(plan[b + 4u]));
}

// A sample of chain entry e's brick at payload-local point `local`; a brick that is not
// resident asks for node n and sets `missing`.
fn sample_local(e: u32, n: u32, local: vec3<f32>) -> f32 {
    let w = plan[P.offs.z + CHAIN_WORDS * e + 1u];
    let word = page[w];
    let state = word >> 30u;
    if (state == PAGE_RESIDENT) {
        return pool_sample_slot(word & PAGE_SLOT_MASK, local);
    }
    if (state == PAGE_UNIFORM) {
        return bitcast<f32>(page[w + page[1]]);
    }
    missing = true;
    atomicStore(&req[n], 1u);
    return 0.0;
}

// Chain entry e's payload-local point of level-0 point p0 (clamped into its level).
fn local_of(e: u32, p0: vec3<f32>) -> vec3<f32> {
    let l = ch_level(e);
    return clamp(level_pos(l, p0), vec3<f32>(0.0), P.levels[l].xyz) - ch_origin(e);
}


fn lambda_of(b: u32, q: vec3<f32>) -> f32 {
    let base = P.offs.w + 4u * b;
    var l = bitcast<f32>(plan[base]);
    let off = plan[base + 2u];
    let count = plan[base + 3u];
    for (var k = 0u; k < count; k++) {
        let o = P.offs2.x + NB_WORDS * (off + k);
        let lo = vec3<f32>(bitcast<f32>(plan[o]), bitcast<f32>(plan[o + 1u]), bitcast<f32>(plan[o + 2u]));
        let hi = vec3<f32>(bitcast<f32>(plan[o + 3u]), bitcast<f32>(plan[o + 4u]), bitcast<f32>(plan[o + 5u]));
        let r = bitcast<f32>(plan[o + 6u]);
        let dv = max(max(lo - q, q - hi), vec3<f32>(0.0));
        let d = max(dv.x, max(dv.y, dv.z));
        let w = max(1.0 - d / P.bmax.w, 0.0);
        l = max(l, r * w);
    }
    return l;
}

// The field at level-0 point p0: with e = NONE the cut's (its cell's node, with the seam blend
// over λ: Ctx::sample_at), else chain entry e's brick of node n alone; y = 0 where no brick is
// drawn. It fetches in one place (a loop over the blend's two bricks), so that the general path
// inlines one texture fetch, not one per brick (every function is inlined).
fn field(p0: vec3<f32>, e: u32, n: u32) -> vec2<f32> {
    var e0 = e;
    var nn = n;
    var e1 = NONE;
    var f = 0.0;
    if (e == NONE) {
        let m = P.grid.w;
        let qm = clamp(level_pos(m, p0), vec3<f32>(0.0), P.top.xyz);
        let c = cell_index(qm);
        nn = cell_node(c);
        let off = node_chain(nn);
        let len = node_len(nn);
        if (len == 0u) { return vec2<f32>(0.0, 0.0); }
        let b = cell_band(c);
        e0 = off;
        if (b != NONE) {
            let own = bitcast<f32>(plan[P.offs.w + 4u * b]);
            let rel = max(lambda_of(b, qm) - own, 0.0);
            let j = min(u32(floor(rel)), len - 1u);
            f = rel - f32(j);
            e0 = off + j;
            if (f > 0.0 && j + 1u < len) { e1 = e0 + 1u; }
        }
    }
    var v = vec2<f32>(0.0);
    for (var k = 0u; k < P.offs3.z; k++) {
        let ek = select(e0, e1, k == 1u);
        if (ek == NONE) { break; }
        v[k] = sample_local(ek, nn, local_of(ek, p0));
    }
    if (e1 != NONE) { return vec2<f32>(v.x + (v.y - v.x) * f, 1.0); }
    return vec2<f32>(v.x, 1.0);
}

fn in_payload(e: u32, p0: vec3<f32>) -> bool {
    let q = local_of(e, p0);
    let top = f32(pool.edge - 1u);
    return all(q >= vec3<f32>(0.0)) && all(q <= vec3<f32>(top));
}

// Central differences of the field at p0 with steps of one voxel of entry e's level, in world
// units (Ctx::gradient_at; with `direct`, Ctx::batch_gradients): with `direct`, points in e's
// payload come from e alone; the others from the field, or e (clamped) where nothing is drawn.
// The loop bounds come from the uniform block (3 and 2) so that the compiler keeps the loops.
fn gradient(p0: vec3<f32>, e: u32, n: u32, direct: bool) -> vec3<f32> {
    let l = ch_level(e);
    let s = P.levels[l].w;
    var g = vec3<f32>(0.0);
    for (var a = 0u; a < P.offs3.y; a++) {
        var v = vec2<f32>(0.0);
        for (var k = 0u; k < P.offs3.z; k++) {
            var q = p0;
            q[a] += select(-s, s, k == 1u);
            var ue = NONE;
            if (direct && in_payload(e, q)) { ue = e; }
            var r = vec2<f32>(0.0);
            for (var t = 0u; t < P.offs3.z; t++) {
                r = field(q, ue, n);
                if (r.y > 0.0 || ue == e) { break; }
                ue = e;
            }
            v[k] = r.x;
        }
        g[a] = (v.y - v.x) * 0.5 / (P.spacing[a] * s);
    }
    return g;
}

// ---- the ray --------------------------------------------------------------------------------

fn p0_at(t: f32) -> vec3<f32> { return o0 + d0 * t; }

fn ceil_index(x: f32) -> u32 {
    if (!(x > 0.0)) { return 0u; }
    if (x >= 4294967040.0) { return 0xffffff00u; }
    return u32(ceil(x));
}

// Pre-integration: composites the open segment up to a sample of value `back` (or alone);
// whether ERT stops the ray.
fn close_segment(has_back: bool, back: f32) -> bool {
    if (!PREINT || st.pend.w == 0.0) { return false; }
    st.pend.w = 0.0;
    let v = st.pend.x;
    let w = u32(st.pend.y);
    let j = u32(st.pend.z);
    var c = vec4<f32>(0.0);
    if (has_back && w == (1u << j) && P.stride_off[j].z != NONE) {
        c = preint_lookup(j, v, back);
    } else {
        let k = classify1(0u, v);
        c = vec4<f32>(k.rgb, 1.0 - powi(1.0 - k.a, w));
    }
    if (!(c.a > 0.0)) { return false; }
    var rgb = c.rgb;
    if (SHADE) { rgb = shade(rgb, st.pend_g.xyz); }
    acc_add(rgb, c.a);
    return saturated();
}

fn proj_add(v: f32) {
    if (is_nan(v)) { return; }
    if (st.proj.w == 0.0) {
        st.proj.x = v;
        st.proj.y = v;
    } else {
        st.proj.x = max(st.proj.x, v);
        st.proj.y = min(st.proj.y, v);
    }
    st.proj.z += v;
    st.proj.w += 1.0;
}

// Iso: one sample at t; returns 1 for a crossing (bracket in st.hit.xy), else 0.
fn take_iso(v: f32, t: f32) -> bool {
    if (is_nan(v)) {
        st.ctl.z &= ~(S_PREV | S_PREV_IN);
        return false;
    }
    let inside = v >= P.up.w;
    var hit = false;
    if (inside) {
        if ((st.ctl.z & S_PREV) == 0u) {
            st.hit.x = t;
            st.hit.y = t;
            hit = true;
        } else if ((st.ctl.z & S_PREV_IN) == 0u) {
            st.hit.x = st.hit.z;
            st.hit.y = t;
            hit = true;
        }
    }
    st.hit.z = t;
    st.ctl.z |= S_PREV;
    if (inside) { st.ctl.z |= S_PREV_IN; } else { st.ctl.z &= ~S_PREV_IN; }
    return hit;
}

// Bisection of the crossing in st.hit and the shaded surface; false where a brick is missing.
fn refine_hit() -> bool {
    var a = st.hit.x;
    var b = st.hit.y;
    let iso = P.up.w;
    if (a < b) {
        for (var k = 0u; k < 12u; k++) {
            let mid = 0.5 * (a + b);
            taken++;
            let r = field(p0_at(mid), NONE, 0u);
            if (r.y > 0.0 && r.x >= iso) { b = mid; } else { a = mid; }
        }
    }
    let p0 = p0_at(b);
    let c = tf_eval(iso);
    var rgb = c.rgb;
    if (SHADE) {
        let m = P.grid.w;
        let qm = clamp(level_pos(m, p0), vec3<f32>(0.0), P.top.xyz);
        let n = cell_node(cell_index(qm));
        if (node_len(n) > 0u) {
            rgb = shade(rgb, gradient(p0, node_chain(n), n, false));
        }
    }
    if (missing) { return false; }
    st.acc = vec4<f32>(rgb, 1.0);
    return true;
}

const R_DONE: u32 = 0u;
const R_WAIT: u32 = 1u;

// DVR's 1D classification of a sample of value v standing for w lattice steps (w < stride only
// at a cell's end, where the opacity is corrected from the finest stride's).
fn dvr_class(v: f32, w: u32, stride: u32, stride_log: u32) -> vec4<f32> {
    // One lookup (the stride's table, or the finest one's corrected for w steps), so that a
    // SIMD software adapter runs one, not both.
    let full = w == stride;
    let c = classify1(select(0u, stride_log, full), v);
    let corrected = 1.0 - exp2(f32(w) * log2(max(1.0 - c.a, 0.0)));
    return vec4<f32>(c.rgb, select(corrected, c.a, full));
}

// Whether DVR needs the sample's gradient (cl: its 1D class where neither table is used).
fn needs_gradient(cl: vec4<f32>) -> bool {
    if (T2D) { return true; }
    if (PREINT) { return SHADE; }
    return SHADE && cl.a > 0.0;
}

// DVR: composites one sample of value v (1D class cl, gradient gr where needed); true when the
// ray stops (early termination).
fn dvr_take(v: f32, cl1: vec4<f32>, gr: vec3<f32>, w: u32, stride: u32, stride_log: u32, empty: bool, banded: bool) -> bool {
    if (PREINT) {
        if (empty || is_nan(v)) {
            // The CPU's seam path closes the segment without stopping.
            return close_segment(false, 0.0) && !banded;
        }
        if (close_segment(true, v)) { return true; }
        st.pend = vec4<f32>(v, f32(w), f32(stride_log), 1.0);
        st.pend_g = vec4<f32>(gr, 1.0);
        return false;
    }
    var cl = cl1;
    if (T2D) {
        let gm = length(gr);
        if (w == stride) {
            cl = classify2(stride_log, v, gm);
        } else {
            let c0 = classify2(0u, v, gm);
            cl = vec4<f32>(c0.rgb, 1.0 - powi(1.0 - c0.a, w));
        }
    }
    if (cl.a > 0.0) {
        var rgb = cl.rgb;
        if (SHADE) { rgb = shade(rgb, gr); }
        acc_add(rgb, cl.a);
        return saturated();
    }
    return false;
}

// One sample of a projection or iso mode; true for an iso crossing (bracket in st.hit).
fn other_take(v: f32, tk: f32) -> bool {
    if (MODE == MODE_ISO) { return take_iso(v, tk); }
    proj_add(v);
    return false;
}

// The march from st.ctl.x to st.ctl.y (Ctx::march): R_DONE when the ray is finished (an iso
// crossing sets S_REFINE for main to refine), R_WAIT when a brick is missing (st.ctl.x then
// names the sample to take again).
//
// Each pass of the outer loop takes one cell's samples, in one of two loops. The fast loop, for
// the common case of one resident brick drawn alone, finds the slot once and reads the texture
// directly: samples, and gradients whose six points lie in the brick's payload (the same values
// as `field`). The general loop takes the rest through `field`: seam bands, uniform and missing
// bricks, and a gradient that reaches outside the payload (the fast loop stops there and the
// general one takes that one sample). On a SIMD software adapter every branch of a loop body
// runs for every lane, taken or not, so the slow path must stay out of the fast loop.
fn march() -> u32 {
    let m = P.grid.w;
    let dt = P.fwd.w;
    let last = st.ctl.y;
    let sm = P.levels[m].w;
    let om = (o0 - vec3<f32>((sm - 1.0) * 0.5)) / sm;
    let dm = d0 / sm;
    let b = P.gorigin.w;
    let g = P.grid.xyz;
    loop {
        let i = st.ctl.x;
        if (i > last) { return R_DONE; }
        let t = f32(i) * dt;
        let qm = clamp(om + dm * t, vec3<f32>(0.0), P.top.xyz);
        let cc = min(vec3<u32>(qm / b), g - vec3<u32>(1u));
        let c = (cc.z * g.y + cc.y) * g.x + cc.x;
        // Where the ray leaves the cell (open on the level's border sides).
        var t_exit = 3.4e38;
        for (var a = 0u; a < 3u; a++) {
            if (dm[a] > 0.0 && cc[a] + 1u < g[a]) {
                t_exit = min(t_exit, (f32(cc[a] + 1u) * b - om[a]) / dm[a]);
            } else if (dm[a] < 0.0 && cc[a] > 0u) {
                t_exit = min(t_exit, (f32(cc[a]) * b - om[a]) / dm[a]);
            }
        }
        var end = last + 1u;
        if (t_exit < 3.0e38) {
            end = clamp(ceil_index(t_exit / dt), i + 1u, last + 1u);
        }
        let n = cell_node(c);
        let flags = node_flags(n);
        let len = node_len(n);
        if (len == 0u) {
            // Nothing drawn here (culled, or left out by empty-space skipping).
            if (close_segment(false, 0.0)) { return R_DONE; }
            if (MODE == MODE_ISO) {
                st.hit.z = f32(end - 1u) * dt;
                st.ctl.z = (st.ctl.z | S_PREV) & ~S_PREV_IN;
            }
            st.ctl.x = end;
            continue;
        }
        if ((flags & N_STANDIN) != 0u) {
            // Drawn from an ancestor while its own brick loads: ask for it.
            atomicStore(&req[n], 1u);
        }
        let e0 = node_chain(n);
        let banded = cell_band(c) != NONE;
        // In a seam band every lattice sample is taken through the blend; in one brick, DVR
        // in a coarser brick takes every 2^(l − m)-th lattice sample, each standing for the
        // lattice steps up to the next (opacity corrected for them).
        let l = ch_level(e0);
        var stride_log = 0u;
        if (MODE == MODE_DVR && !banded) { stride_log = min(l - m, P.counts.y - 1u); }
        let stride = 1u << stride_log;
        let empty = !banded && (flags & N_VISIBLE) == 0u;
        let top_l = P.levels[l].xyz;
        let org = ch_origin(e0);
        let edge = f32(pool.edge - 1u);
        let s = P.levels[l].w;
        var fast = false;
        var at = SlotPlace(0u, vec3<f32>(0.0), vec3<f32>(0.0));
        var cbase = 0u;
        if (!banded) {
            let word = page[plan[P.offs.z + CHAIN_WORDS * e0 + 1u]];
            if ((word >> 30u) == PAGE_RESIDENT) {
                fast = true;
                at = slot_place(word & PAGE_SLOT_MASK);
                cbase = (word & PAGE_SLOT_MASK) * P.size.w;
            }
        }
        // The ray in this brick's payload-local coordinates, for its macro-cells.
        let olv = (o0 - vec3<f32>((s - 1.0) * 0.5)) / s;
        let ol = olv - org;
        let dl = d0 / s;
        let nc = P.size.z;
        var k = i;
        // The fast loop's next sample that must look at its macro-cell.
        var checked = 0u;
        // The general loop's end: the cell's, or one sample after the fast loop's stop.
        var gend = end;
        if (fast) {
            loop {
                if (k >= end) { break; }
                let next = min(((k >> stride_log) + 1u) << stride_log, end);
                let tk = f32(k) * dt;
                let lp = olv + dl * tk;
                let loc = clamp(lp, vec3<f32>(0.0), top_l) - org;
                if (P.offs3.w != 0u && k >= checked) {
                    // Macro-cells that cannot show anything are crossed unsampled, resuming at
                    // the first lattice sample (a stride multiple) past them (Ctx::march). A
                    // cell that can is checked once: the samples up to its exit are taken.
                    let mc = min(vec3<u32>(max(loc, vec3<f32>(0.0)) / 8.0), vec3<u32>(nc - 1u));
                    let ci = (mc.z * nc + mc.y) * nc + mc.x;
                    var r = (cells[cbase + ci / 4u] >> (8u * (ci % 4u))) & 0xffu;
                    if (r == 0u && (MODE == MODE_MIP || MODE == MODE_MINIP) && st.proj.w > 0.0) {
                        // A visible cell whose range cannot change the projection: leave it.
                        let rb = cbase + (nc * nc * nc + 3u) / 4u + 2u * ci;
                        let lo = bitcast<f32>(cells[rb]);
                        let hi = bitcast<f32>(cells[rb + 1u]);
                        let none = is_nan(lo) || is_nan(hi) || lo > hi;
                        if (none || (MODE == MODE_MIP && hi <= st.proj.x) || (MODE == MODE_MINIP && lo >= st.proj.y)) {
                            r = 1u;
                        }
                    }
                    // Where the ray leaves the cube of cells within max(r, 1) − 1 of this one,
                    // a little short of it, so that f32 rounding never passes a sample beyond.
                    let rr = max(r, 1u);
                    var te = 3.4e38;
                    for (var a = 0u; a < 3u; a++) {
                        if (dl[a] > 0.0) {
                            te = min(te, (f32(mc[a] + rr) * 8.0 - ol[a]) / dl[a]);
                        } else if (dl[a] < 0.0) {
                            te = min(te, (f32(max(i32(mc[a]) - i32(rr) + 1, 0)) * 8.0 - ol[a]) / dl[a]);
                        }
                    }
                    let nk = max(ceil_index(te / dt - 1e-3), k + 1u);
                    if (r == 0u) {
                        checked = nk;
                    } else {
                        if (close_segment(false, 0.0)) { return R_DONE; }
                        k = min((nk + stride - 1u) & ~(stride - 1u), end);
                        if (MODE == MODE_ISO) {
                            st.hit.z = f32(k - 1u) * dt;
                            st.ctl.z = (st.ctl.z | S_PREV) & ~S_PREV_IN;
                        }
                        continue;
                    }
                }
                let v = slot_fetch(at, loc);
                if (MODE == MODE_DVR) {
                    var cl = vec4<f32>(0.0);
                    if (!T2D && !PREINT) { cl = dvr_class(v, next - k, stride, stride_log); }
                    var gr = vec3<f32>(0.0);
                    if (needs_gradient(cl)) {
                        let lo = clamp(lp - 1.0, vec3<f32>(0.0), top_l) - org;
                        let hi = clamp(lp + 1.0, vec3<f32>(0.0), top_l) - org;
                        if (!(all(lo >= vec3<f32>(0.0)) && all(hi <= vec3<f32>(edge)))) {
                            // A point of the central differences is outside this payload.
                            gend = next;
                            break;
                        }
                        for (var a = 0u; a < P.offs3.y; a++) {
                            var dv = vec2<f32>(0.0);
                            for (var kk = 0u; kk < P.offs3.z; kk++) {
                                var q = lp;
                                q[a] += select(-1.0, 1.0, kk == 1u);
                                dv[kk] = slot_fetch(at, clamp(q, vec3<f32>(0.0), top_l) - org);
                            }
                            gr[a] = (dv.y - dv.x) * 0.5 / (P.spacing[a] * s);
                        }
                    }
                    taken++;
                    if (dvr_take(v, cl, gr, next - k, stride, stride_log, empty, false)) { return R_DONE; }
                } else {
                    taken++;
                    if (other_take(v, tk)) {
                        st.ctl.z |= S_REFINE;
                        st.ctl.x = k + 1u;
                        return R_DONE;
                    }
                }
                k = next;
            }
            st.ctl.x = k;
            if (k >= end) { continue; }
        }
        let fe = select(e0, NONE, banded);
        loop {
            if (k >= gend) { break; }
            let next = min((k / stride + 1u) * stride, end);
            let w = next - k;
            let tk = f32(k) * dt;
            let p0 = p0_at(tk);
            let r = field(p0, fe, n);
            if (missing) { st.ctl.x = k; return R_WAIT; }
            taken++;
            if (r.y > 0.0) {
                let v = r.x;
                if (MODE == MODE_DVR) {
                    var cl = vec4<f32>(0.0);
                    if (!T2D && !PREINT) { cl = dvr_class(v, w, stride, stride_log); }
                    var gr = vec3<f32>(0.0);
                    if (needs_gradient(cl)) {
                        gr = gradient(p0, e0, n, !banded);
                        if (missing) { st.ctl.x = k; return R_WAIT; }
                    }
                    if (dvr_take(v, cl, gr, w, stride, stride_log, empty, banded)) { return R_DONE; }
                } else if (other_take(v, tk)) {
                    st.ctl.z |= S_REFINE;
                    st.ctl.x = k + 1u;
                    return R_DONE;
                }
            }
            k = next;
            // Progress is kept sample by sample, so a later wait resumes here.
            st.ctl.x = k;
        }
        st.ctl.x = max(st.ctl.x, gend);
    }
    return R_DONE;
}

fn finish_pixel(pix: u32) {
    var acc = st.acc;
    let md = MODE;
    if (md == MODE_MIP || md == MODE_MINIP || md == MODE_AVG) {
        if (st.proj.w > 0.0) {
            var v = st.proj.x;
            if (md == MODE_MINIP) { v = st.proj.y; }
            if (md == MODE_AVG) { v = st.proj.z / st.proj.w; }
            let c = tf_eval(v);
            acc = vec4<f32>(c.rgb * c.a, c.a);
        }
    }
    out_px[pix] = vec4<f32>(acc.rgb + (1.0 - acc.a) * P.background.rgb, acc.a);
}

@compute @workgroup_size(8, 8)
fn main(@builtin(global_invocation_id) id: vec3<u32>) {
    let w = P.size.x;
    let h = P.size.y;
    if (id.x >= w || id.y >= h) { return; }
    let pix = id.y * w + id.x;
    // A frame's first pass starts every ray (the buffer is zero): no state to read.
    if (P.top.w != 0.0) {
        st = RayState(vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0), vec4<u32>(0u));
    } else {
        st = states[pix];
    }
    if ((st.ctl.z & S_DONE) != 0u) { return; }
    missing = false;
    taken = 0u;
    // The pixel's ray (Camera::ray at the pixel centre).
    let x = f32(id.x) + 0.5;
    let y = f32(id.y) + 0.5;
    let fw = f32(w);
    let fh = f32(h);
    let u = (2.0 * x - fw) / fh;
    let vv = (fh - 2.0 * y) / fh;
    let sx = P.right.xyz * (u * P.eye.w);
    let sy = P.up.xyz * (vv * P.eye.w);
    var origin = P.eye.xyz;
    var dir = P.fwd.xyz;
    if (P.spacing.w == 0.0) {
        dir = normalize(P.fwd.xyz + sx + sy);
    } else {
        origin = P.eye.xyz + sx + sy;
    }
    view = -dir;
    o0 = (origin - P.gorigin.xyz) / P.spacing.xyz;
    d0 = dir / P.spacing.xyz;
    if ((st.ctl.z & S_STARTED) == 0u) {
        st.ctl.z |= S_STARTED;
        // Aabb::clip, then lattice_range.
        var t0 = 0.0;
        var t1 = 3.4e38;
        var hit = true;
        for (var a = 0u; a < 3u; a++) {
            let o = origin[a];
            let d = dir[a];
            let lo = P.bmin[a];
            let hi = P.bmax[a];
            if (d == 0.0) {
                if (o < lo || o > hi) { hit = false; }
                continue;
            }
            let inv = 1.0 / d;
            var ta = (lo - o) * inv;
            var tb = (hi - o) * inv;
            if (ta > tb) {
                let s = ta;
                ta = tb;
                tb = s;
            }
            t0 = max(t0, ta);
            t1 = min(t1, tb);
            if (t0 > t1) { hit = false; }
        }
        let dt = P.fwd.w;
        let lo = ceil(max(t0, 0.0) / dt);
        let hi = floor(t1 / dt);
        if (!hit || hi < lo || hi > 2.0e9) {
            // Nothing to keep: a later pass finds the same miss.
            finish_pixel(pix);
            return;
        }
        st.ctl.x = u32(lo);
        st.ctl.y = u32(hi);
        atomicAdd(&req[P.counts.w + 2u], 1u);
    }
    var r = R_DONE;
    if ((st.ctl.z & S_REFINE) == 0u) {
        r = march();
        if (r == R_DONE && (st.ctl.z & S_REFINE) == 0u) {
            // The last segment ends with the ray.
            close_segment(false, 0.0);
        }
    }
    // An iso crossing, found now or in an earlier pass: its bisection and shading (here, out
    // of the march's loops, so that the SIMD lanes that march do not run it masked).
    if (MODE == MODE_ISO && r == R_DONE && (st.ctl.z & S_REFINE) != 0u) {
        if (!refine_hit()) { r = R_WAIT; }
    }
    if (r == R_DONE) {
        st.ctl.z |= S_DONE;
    } else {
        atomicAdd(&req[P.counts.w], 1u);
    }
    atomicAdd(&req[P.counts.w + 1u], taken);
    finish_pixel(pix);
    // A finished ray keeps only its flags (later passes skip it); a waiting one all of it.
    if (r == R_DONE) {
        states[pix].ctl = st.ctl;
    } else {
        states[pix] = st;
    }
}
