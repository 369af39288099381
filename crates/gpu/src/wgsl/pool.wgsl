// The brick pool and page table as a shader sees them: bind group 0 of any shader that samples
// bricks (the host side is crates/gpu/src/shader.rs; the word layout is crates/gpu/src/page.rs).

struct AtlasInfo {
    grid: vec3<u32>,       // slots along x, y, z
    first_slot: u32,       // pool slot of this atlas's slot (0, 0, 0)
    inv_extent: vec3<f32>, // 1 / texel extent
    pad: u32,
}

struct PoolInfo {
    edge: u32,             // slot edge in texels, B + 2A
    atlas_count: u32,
    scale: f32,            // data = texel * scale + offset
    offset: f32,
    atlases: array<AtlasInfo, 4>,
}

@group(0) @binding(0) var<storage, read> page: array<u32>;
@group(0) @binding(1) var<uniform> pool: PoolInfo;
@group(0) @binding(2) var pool_sampler: sampler;
@group(0) @binding(3) var atlas0: texture_3d<f32>;
@group(0) @binding(4) var atlas1: texture_3d<f32>;
@group(0) @binding(5) var atlas2: texture_3d<f32>;
@group(0) @binding(6) var atlas3: texture_3d<f32>;

// The pool's atlas count where a pipeline fixes it (1: one texture, no switch per sample; on a
// SIMD software adapter every case of the switch would run), else 4 (any).
override POOL_ATLASES: u32 = 4u;

const PAGE_NOT_RESIDENT: u32 = 0u;
const PAGE_RESIDENT: u32 = 1u;
const PAGE_UNIFORM: u32 = 2u;
const PAGE_EMPTY_BIT: u32 = 0x20000000u;
const PAGE_SLOT_MASK: u32 = 0x1fffffffu;

// The entry word of brick `brick` of level `level` (both inside the table).
fn page_word(level: u32, brick: vec3<u32>) -> u32 {
    let h = 4u + 4u * level;
    return page[h] + (brick.z * page[h + 2u] + brick.y) * page[h + 1u] + brick.x;
}

// Where slot `slot` lies: its atlas and the texture coordinate of its texel (0, 0, 0)'s corner.
struct SlotPlace {
    atlas: u32,
    corner: vec3<f32>, // texel coordinates of the slot's first texel, + 0.5 (texel centres)
    inv: vec3<f32>,    // 1 / the atlas's texel extent
}

fn slot_place(slot: u32) -> SlotPlace {
    var a = 0u;
    for (var i = 1u; i < pool.atlas_count; i++) {
        if (slot >= pool.atlases[i].first_slot) {
            a = i;
        }
    }
    let info = pool.atlases[a];
    let s = slot - info.first_slot;
    let c = vec3<u32>(s % info.grid.x, (s / info.grid.x) % info.grid.y, s / (info.grid.x * info.grid.y));
    return SlotPlace(a, vec3<f32>(c * pool.edge) + 0.5, info.inv_extent);
}

// Trilinear sample of the slot at `at` at payload-local point `q` (payload voxel centres at
// integers), clamped into the slot so that the filter never reads a neighbouring slot.
fn slot_fetch(at: SlotPlace, q: vec3<f32>) -> f32 {
    let top = f32(pool.edge - 1u);
    let t = (at.corner + clamp(q, vec3<f32>(0.0), vec3<f32>(top))) * at.inv;
    var texel = 0.0;
    if (POOL_ATLASES == 1u) {
        texel = textureSampleLevel(atlas0, pool_sampler, t, 0.0).r;
    } else {
        switch at.atlas {
            case 0u: { texel = textureSampleLevel(atlas0, pool_sampler, t, 0.0).r; }
            case 1u: { texel = textureSampleLevel(atlas1, pool_sampler, t, 0.0).r; }
            case 2u: { texel = textureSampleLevel(atlas2, pool_sampler, t, 0.0).r; }
            default: { texel = textureSampleLevel(atlas3, pool_sampler, t, 0.0).r; }
        }
    }
    return texel * pool.scale + pool.offset;
}

fn pool_sample_slot(slot: u32, q: vec3<f32>) -> f32 {
    return slot_fetch(slot_place(slot), q);
}

struct PoolSample {
    value: f32,
    level: u32,  // the level the value came from (an ancestor's where the brick was missing)
    found: u32,  // 0: neither the brick nor an ancestor is resident or uniform
}

// Sample of level `level` at level voxel point `p`: from the brick whose core holds p if it is
// resident or uniform, else from its nearest such ancestor (at the same point, in that level's
// coordinates: p' = (p - 0.5) / 2 per level up).
fn pool_sample(level: u32, p: vec3<f32>) -> PoolSample {
    let levels = page[0];
    let b = f32(page[2]);
    let apron = f32(page[3]);
    var l = level;
    var q = p;
    loop {
        if (l >= levels) {
            break;
        }
        let h = 4u + 4u * l;
        let bricks = vec3<u32>(page[h + 1u], page[h + 2u], page[h + 3u]);
        let brick = min(vec3<u32>(max(q, vec3<f32>(0.0)) / b), bricks - 1u);
        let w = page_word(l, brick);
        let e = page[w];
        let state = e >> 30u;
        if (state == PAGE_UNIFORM) {
            return PoolSample(bitcast<f32>(page[w + page[1]]), l, 1u);
        }
        if (state == PAGE_RESIDENT) {
            let local = q - (vec3<f32>(brick) * b - apron);
            return PoolSample(pool_sample_slot(e & PAGE_SLOT_MASK, local), l, 1u);
        }
        q = (q - 0.5) * 0.5;
        l += 1u;
    }
    return PoolSample(0.0, l, 0u);
}
