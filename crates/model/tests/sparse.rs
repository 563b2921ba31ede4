//! The sparse module (`proood_model::sparse`) against independent computations: submanifold
//! convs against a dense `conv3d` over the zero-filled grid read at the active sites (k = 1,
//! 3, 5, dilation 2, with and without bias, C_in != C_out, both lookups, border / single /
//! zero / many sites), the released 1x1x1 quirk against a hand computation, rulebooks shared
//! vs rebuilt, scatter mean / max against plain loops, checkpoint keys, gradients, and the
//! errors for bad input.

use std::collections::BTreeMap;

use proood_model::ModelError;
use proood_model::sparse::{
    Cells, Lookup, OneByOne, Rulebook, Sites, SubMConv3d, SubMConvConfig, site_batch_norm,
    subm_conv3d,
};
use tch::nn::{self, ModuleT};
use tch::{Device, Kind, Tensor};

/// splitmix64: a small deterministic generator (independent of libtorch's global RNG).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    /// Uniform in [-1, 1).
    fn unit(&mut self) -> f32 {
        ((self.next() >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
    fn floats(&mut self, n: usize) -> Vec<f32> {
        (0..n).map(|_| self.unit()).collect()
    }
}

/// `n` distinct random voxels of `grid` (the 8 corners first when `corners`), in random order.
fn random_coords(rng: &mut Rng, grid: [i64; 3], n: usize, corners: bool) -> Vec<[i64; 3]> {
    let vol = (grid[0] * grid[1] * grid[2]) as usize;
    assert!(n <= vol);
    let mut all: Vec<usize> = (0..vol).collect();
    for i in (1..vol).rev() {
        let j = rng.below(i as u64 + 1) as usize;
        all.swap(i, j);
    }
    let to_c = |f: usize| {
        let f = f as i64;
        [
            f / (grid[1] * grid[2]),
            (f / grid[2]) % grid[1],
            f % grid[2],
        ]
    };
    let mut out: Vec<[i64; 3]> = Vec::with_capacity(n);
    if corners {
        for m in 0..8 {
            let c = [0, 1, 2].map(|a| if m >> a & 1 == 1 { grid[a] - 1 } else { 0 });
            if !out.contains(&c) && out.len() < n {
                out.push(c);
            }
        }
    }
    for f in all {
        if out.len() == n {
            break;
        }
        let c = to_c(f);
        if !out.contains(&c) {
            out.push(c);
        }
    }
    // shuffle so the corners are not the first rows
    for i in (1..out.len()).rev() {
        let j = rng.below(i as u64 + 1) as usize;
        out.swap(i, j);
    }
    out
}

fn coords_tensor(c: &[[i64; 3]]) -> Tensor {
    let flat: Vec<i64> = c.iter().flatten().copied().collect();
    Tensor::from_slice(&flat).reshape([c.len() as i64, 3])
}

fn to_vec_f64(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1)).unwrap()
}

/// Dense reference: features scattered into a zero grid by a plain loop, `conv3d` in float64
/// with the weight permuted to [C_out, C_in, k, k, k], read back at the sites by a loop.
fn dense_reference(
    coords: &[[i64; 3]],
    grid: [i64; 3],
    feats: &Tensor,
    weight: &Tensor,
    bias: Option<&Tensor>,
    dilation: i64,
) -> Tensor {
    let n = coords.len();
    let c_in = weight.size()[4];
    let c_out = weight.size()[0];
    let k = weight.size()[1];
    let f = to_vec_f64(feats);
    let vol = (grid[0] * grid[1] * grid[2]) as usize;
    let mut dense = vec![0f64; c_in as usize * vol];
    let flat = |c: &[i64; 3]| ((c[0] * grid[1] + c[1]) * grid[2] + c[2]) as usize;
    for (s, c) in coords.iter().enumerate() {
        for ch in 0..c_in as usize {
            dense[ch * vol + flat(c)] = f[s * c_in as usize + ch];
        }
    }
    let x = Tensor::from_slice(&dense).reshape([1, c_in, grid[0], grid[1], grid[2]]);
    let w = weight
        .to_kind(Kind::Double)
        .permute([0, 4, 1, 2, 3])
        .contiguous();
    let b = bias.map(|b| b.to_kind(Kind::Double));
    let pad = dilation * (k / 2);
    let y = x.conv3d(&w, b.as_ref(), [1, 1, 1], [pad, pad, pad], [dilation; 3], 1);
    let yv = to_vec_f64(&y);
    let mut out = vec![0f64; n * c_out as usize];
    for (s, c) in coords.iter().enumerate() {
        for ch in 0..c_out as usize {
            out[s * c_out as usize + ch] = yv[ch * vol + flat(c)];
        }
    }
    Tensor::from_slice(&out).reshape([n as i64, c_out])
}

/// max |a - b| <= tol * max(|b|), both as float64.
fn assert_close(a: &Tensor, b: &Tensor, tol: f64, what: &str) {
    assert_eq!(a.size(), b.size(), "{what}: shapes differ");
    if a.numel() == 0 {
        return;
    }
    let a = a.to_device(Device::Cpu).to_kind(Kind::Double);
    let b = b.to_device(Device::Cpu).to_kind(Kind::Double);
    let scale = b.abs().max().double_value(&[]).max(1e-30);
    let diff = (&a - &b).abs().max().double_value(&[]);
    assert!(
        diff <= tol * scale,
        "{what}: max abs diff {diff:e} > {tol:e} * {scale:e}"
    );
}

fn weight_tensor(rng: &mut Rng, c_out: i64, k: i64, c_in: i64) -> Tensor {
    let n = (c_out * k * k * k * c_in) as usize;
    Tensor::from_slice(&rng.floats(n)).reshape([c_out, k, k, k, c_in])
}

struct Case {
    grid: [i64; 3],
    n: usize,
    k: i64,
    dilation: i64,
    c_in: i64,
    c_out: i64,
    bias: bool,
}

fn check_case(rng: &mut Rng, case: &Case, lookup: Lookup, device: Device) {
    let coords = random_coords(rng, case.grid, case.n, case.n >= 8);
    let sites =
        Sites::with_lookup(&coords_tensor(&coords).to_device(device), case.grid, lookup).unwrap();
    assert_eq!(sites.lookup(), lookup);
    let feats = Tensor::from_slice(&rng.floats(case.n * case.c_in as usize))
        .reshape([case.n as i64, case.c_in]);
    let w = weight_tensor(rng, case.c_out, case.k, case.c_in);
    let b = case
        .bias
        .then(|| Tensor::from_slice(&rng.floats(case.c_out as usize)));
    let rb = sites.rulebook(case.k, case.dilation).unwrap();
    let ours = subm_conv3d(
        &feats.to_device(device),
        &w.to_device(device),
        b.as_ref().map(|b| b.to_device(device)).as_ref(),
        &rb,
        OneByOne::Standard,
    )
    .unwrap();
    assert_eq!(ours.device(), device);
    let reference = dense_reference(&coords, case.grid, &feats, &w, b.as_ref(), case.dilation);
    assert_close(
        &ours,
        &reference,
        1e-5,
        &format!(
            "grid {:?} n {} k {} d {} {}->{} bias {} {lookup:?} {device:?}",
            case.grid, case.n, case.k, case.dilation, case.c_in, case.c_out, case.bias
        ),
    );
}

/// The CPU, and the first CUDA device when there is one (the same tests then check the GPU).
fn devices() -> Vec<Device> {
    let mut d = vec![Device::Cpu];
    if tch::Cuda::is_available() {
        d.push(Device::Cuda(0));
    }
    d
}

#[test]
fn subm_conv_equals_dense_conv3d_at_the_sites() {
    let mut rng = Rng(11);
    let cases = [
        // k = 1, standard convention, C_in != C_out, with and without bias
        Case {
            grid: [5, 6, 7],
            n: 60,
            k: 1,
            dilation: 1,
            c_in: 3,
            c_out: 5,
            bias: true,
        },
        Case {
            grid: [5, 6, 7],
            n: 60,
            k: 1,
            dilation: 1,
            c_in: 4,
            c_out: 2,
            bias: false,
        },
        // k = 3: sparse, dense (many sites), full grid, single site, zero sites
        Case {
            grid: [5, 6, 7],
            n: 40,
            k: 3,
            dilation: 1,
            c_in: 4,
            c_out: 6,
            bias: false,
        },
        Case {
            grid: [5, 6, 7],
            n: 150,
            k: 3,
            dilation: 1,
            c_in: 3,
            c_out: 2,
            bias: true,
        },
        Case {
            grid: [4, 3, 5],
            n: 60,
            k: 3,
            dilation: 1,
            c_in: 2,
            c_out: 3,
            bias: true,
        },
        Case {
            grid: [6, 6, 6],
            n: 1,
            k: 3,
            dilation: 1,
            c_in: 3,
            c_out: 4,
            bias: true,
        },
        Case {
            grid: [6, 6, 6],
            n: 0,
            k: 3,
            dilation: 1,
            c_in: 3,
            c_out: 4,
            bias: false,
        },
        // thin grids: one axis of size 1 and 2
        Case {
            grid: [1, 7, 6],
            n: 20,
            k: 3,
            dilation: 1,
            c_in: 2,
            c_out: 2,
            bias: false,
        },
        Case {
            grid: [2, 9, 3],
            n: 30,
            k: 3,
            dilation: 1,
            c_in: 5,
            c_out: 3,
            bias: false,
        },
        // k = 5 and dilation 2
        Case {
            grid: [6, 7, 8],
            n: 120,
            k: 5,
            dilation: 1,
            c_in: 3,
            c_out: 4,
            bias: true,
        },
        Case {
            grid: [7, 6, 9],
            n: 100,
            k: 3,
            dilation: 2,
            c_in: 4,
            c_out: 3,
            bias: false,
        },
        // k = 7 on a grid smaller than the kernel along one axis
        Case {
            grid: [5, 8, 8],
            n: 90,
            k: 7,
            dilation: 1,
            c_in: 2,
            c_out: 3,
            bias: false,
        },
        // more channels
        Case {
            grid: [8, 8, 8],
            n: 200,
            k: 3,
            dilation: 1,
            c_in: 16,
            c_out: 24,
            bias: true,
        },
    ];
    for device in devices() {
        for case in &cases {
            for lookup in [Lookup::Dense, Lookup::Sorted] {
                check_case(&mut rng, case, lookup, device);
            }
        }
    }
}

#[test]
fn layer_forward_matches_dense_and_gradients_match() {
    let mut rng = Rng(5);
    let grid = [6, 5, 7];
    let coords = random_coords(&mut rng, grid, 70, true);
    let sites = Sites::new(&coords_tensor(&coords), grid).unwrap();
    let vs = nn::VarStore::new(Device::Cpu);
    let conv = SubMConv3d::new(
        &(vs.root() / "conv"),
        3,
        4,
        3,
        SubMConvConfig::new(OneByOne::Standard).with_bias(true),
    )
    .unwrap();
    let feats = Tensor::from_slice(&rng.floats(70 * 3)).reshape([70, 3]);
    let out = conv.forward_sites(&feats, &sites).unwrap();
    let reference = dense_reference(&coords, grid, &feats, &conv.weight, conv.bias.as_ref(), 1);
    assert_close(&out, &reference, 1e-5, "SubMConv3d layer");

    // gradients w.r.t. features, weight and bias against the dense conv's (float64)
    let probe = Tensor::from_slice(&rng.floats(70 * 4))
        .reshape([70, 4])
        .to_kind(Kind::Double);
    let f = feats.to_kind(Kind::Double).set_requires_grad(true);
    let w = conv
        .weight
        .detach()
        .to_kind(Kind::Double)
        .set_requires_grad(true);
    let b = conv
        .bias
        .as_ref()
        .unwrap()
        .detach()
        .to_kind(Kind::Double)
        .set_requires_grad(true);
    let rb = sites.rulebook(3, 1).unwrap();
    let y = subm_conv3d(&f, &w, Some(&b), &rb, OneByOne::Standard).unwrap();
    let g = Tensor::run_backward(
        &[(&y * &probe).sum(Kind::Double)],
        &[&f, &w, &b],
        false,
        false,
    );
    // dense: scatter by index_put so the graph reaches the features
    let keys = sites.keys().shallow_clone();
    let f2 = feats.to_kind(Kind::Double).set_requires_grad(true);
    let w2 = conv
        .weight
        .detach()
        .to_kind(Kind::Double)
        .set_requires_grad(true);
    let b2 = conv
        .bias
        .as_ref()
        .unwrap()
        .detach()
        .to_kind(Kind::Double)
        .set_requires_grad(true);
    let vol = grid[0] * grid[1] * grid[2];
    let dense = Tensor::zeros([vol, 3], (Kind::Double, Device::Cpu))
        .index_put(&[Some(&keys)], &f2, false)
        .transpose(0, 1)
        .reshape([1, 3, grid[0], grid[1], grid[2]]);
    let yd = dense.conv3d(
        &w2.permute([0, 4, 1, 2, 3]),
        Some(&b2),
        [1, 1, 1],
        [1, 1, 1],
        [1, 1, 1],
        1,
    );
    let yd = yd.reshape([4, vol]).index_select(1, &keys).transpose(0, 1);
    let gd = Tensor::run_backward(
        &[(&yd * &probe).sum(Kind::Double)],
        &[&f2, &w2, &b2],
        false,
        false,
    );
    for (name, (a, b)) in ["features", "weight", "bias"]
        .iter()
        .zip(g.iter().zip(gd.iter()))
    {
        assert_close(a, b, 1e-10, &format!("gradient w.r.t. {name}"));
    }
}

#[test]
fn one_by_one_as_released_against_hand_computation() {
    // Stored weight [C_out = 2, 1, 1, 1, C_in = 3] = 1..6 (row-major), features [1, 10, 100].
    let w = Tensor::from_slice(&[1f32, 2., 3., 4., 5., 6.]).reshape([2, 1, 1, 1, 3]);
    let f = Tensor::from_slice(&[1f32, 10., 100., 0., 1., 0.]).reshape([2, 3]);
    let sites = Sites::new(
        &Tensor::from_slice(&[0i64, 0, 0, 0, 0, 1]).reshape([2, 3]),
        [1, 1, 2],
    )
    .unwrap();
    let rb = sites.rulebook(1, 1).unwrap();
    // As released: f @ W.reshape(3, 2) = f @ [[1, 2], [3, 4], [5, 6]]
    //   row 0: [1*1 + 10*3 + 100*5, 1*2 + 10*4 + 100*6] = [531, 642]; row 1: [3, 4]
    let released = subm_conv3d(&f, &w, None, &rb, OneByOne::AsReleased).unwrap();
    assert_eq!(to_vec_f64(&released), vec![531.0, 642.0, 3.0, 4.0]);
    // Standard: f @ W[:, 0, 0, 0, :]^T = f @ [[1, 4], [2, 5], [3, 6]]
    //   row 0: [1 + 20 + 300, 4 + 50 + 600] = [321, 654]; row 1: [2, 5]
    let standard = subm_conv3d(&f, &w, None, &rb, OneByOne::Standard).unwrap();
    assert_eq!(to_vec_f64(&standard), vec![321.0, 654.0, 2.0, 5.0]);

    // Square (the released layers_in.0 shape [C, 1, 1, 1, C]), through the layer, with bias:
    // W = [[1, 2], [3, 4]] stored [C_out, C_in]; as released f @ [[1, 2], [3, 4]].
    let vs = nn::VarStore::new(Device::Cpu);
    let conv = SubMConv3d::new(
        &vs.root(),
        2,
        2,
        1,
        SubMConvConfig::new(OneByOne::AsReleased).with_bias(true),
    )
    .unwrap();
    tch::no_grad(|| {
        conv.weight
            .shallow_clone()
            .copy_(&Tensor::from_slice(&[1f32, 2., 3., 4.]).reshape([2, 1, 1, 1, 2]));
        conv.bias
            .as_ref()
            .unwrap()
            .shallow_clone()
            .copy_(&Tensor::from_slice(&[0.5f32, -0.5]));
    });
    let f = Tensor::from_slice(&[1f32, 10., 2., 3.]).reshape([2, 2]);
    let out = conv.forward(&f, &rb).unwrap();
    // row 0: [1*1 + 10*3, 1*2 + 10*4] + b = [31.5, 41.5]; row 1: [2 + 9, 4 + 12] + b = [11.5, 15.5]
    assert_eq!(to_vec_f64(&out), vec![31.5, 41.5, 11.5, 15.5]);
}

#[test]
fn rulebook_pairs_follow_the_kernel_axes() {
    // sites 0 (0,0,0), 1 (0,0,1), 2 (1,1,1), 3 (2,2,2) on a 3x3x3 grid
    let coords = Tensor::from_slice(&[0i64, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2]).reshape([4, 3]);
    let sites = Sites::new(&coords, [3, 3, 3]).unwrap();
    let rb = Rulebook::build(&sites, 3, 1).unwrap();
    assert_eq!(rb.n_offsets(), 27);
    assert_eq!(rb.centre(), 13);
    assert!(rb.pairs(13).is_none());
    assert_eq!(rb.pair_count(13), 4);
    let pairs = |o: i64| -> Vec<(i64, i64)> {
        let (i, out) = rb.pairs(o).unwrap();
        let i = Vec::<i64>::try_from(i).unwrap();
        let out = Vec::<i64>::try_from(out).unwrap();
        let mut v: Vec<(i64, i64)> = i.into_iter().zip(out).collect();
        v.sort();
        v
    };
    // offset (1, 1, 2) = index 14, displacement (0, 0, +1): output 0 reads input 1
    assert_eq!(rb.displacement(14), Some([0, 0, 1]));
    assert_eq!(pairs(14), vec![(1, 0)]);
    // its mirror (1, 1, 0) = index 12, displacement (0, 0, -1): output 1 reads input 0
    assert_eq!(rb.displacement(12), Some([0, 0, -1]));
    assert_eq!(pairs(12), vec![(0, 1)]);
    // offset (2, 2, 2) = 26, (+1, +1, +1): 0 reads 2, 2 reads 3; (2, 2, 1) = 25: 1 reads 2
    assert_eq!(pairs(26), vec![(2, 0), (3, 2)]);
    assert_eq!(pairs(25), vec![(2, 1)]);
    assert_eq!(pairs(0), vec![(0, 2), (2, 3)]);
    assert_eq!(rb.displacement(5), Some([-1, 0, 1]));
    assert_eq!(rb.total_pairs(), 4 + 2 * (1 + 2 + 1));
    // dilation 2: (+2, +2, +2) links (0,0,0) and (2,2,2)
    let rb2 = Rulebook::build(&sites, 3, 2).unwrap();
    assert_eq!(rb2.displacement(26), Some([2, 2, 2]));
    let (i, o) = rb2.pairs(26).unwrap();
    assert_eq!(Vec::<i64>::try_from(i).unwrap(), vec![3]);
    assert_eq!(Vec::<i64>::try_from(o).unwrap(), vec![0]);
    assert_eq!(rb2.total_pairs(), 4 + 2);
    // k = 1: the identity only
    let rb1 = Rulebook::build(&sites, 1, 1).unwrap();
    assert_eq!((rb1.n_offsets(), rb1.total_pairs()), (1, 4));
}

#[test]
fn rulebook_shared_by_two_layers_equals_rebuilt() {
    let mut rng = Rng(3);
    let grid = [10, 9, 8];
    let coords = random_coords(&mut rng, grid, 300, true);
    let sites = Sites::new(&coords_tensor(&coords), grid).unwrap();
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = SubMConvConfig::new(OneByOne::Standard);
    let a = SubMConv3d::new(&(vs.root() / "a"), 8, 8, 3, cfg).unwrap();
    let b = SubMConv3d::new(&(vs.root() / "b"), 8, 8, 3, cfg.with_bias(true)).unwrap();
    let feats = Tensor::from_slice(&rng.floats(300 * 8)).reshape([300, 8]);

    let shared = sites.rulebook(3, 1).unwrap();
    let y_shared = b
        .forward(&a.forward(&feats, &shared).unwrap(), &shared)
        .unwrap();
    let again = sites.rulebook(3, 1).unwrap();
    assert_eq!(
        sites.cached_rulebooks(),
        1,
        "the second request is served from the cache"
    );
    for o in 0..27 {
        if let (Some((i1, o1)), Some((i2, o2))) = (shared.pairs(o), again.pairs(o)) {
            assert_eq!(
                i1.data_ptr(),
                i2.data_ptr(),
                "cached rulebooks share their indices"
            );
            assert_eq!(o1.data_ptr(), o2.data_ptr());
        }
    }
    let ra = Rulebook::build(&sites, 3, 1).unwrap();
    let rb = Rulebook::build(&sites, 3, 1).unwrap();
    let y_rebuilt = b.forward(&a.forward(&feats, &ra).unwrap(), &rb).unwrap();
    assert!(
        y_shared.equal(&y_rebuilt),
        "shared and rebuilt rulebooks give identical results"
    );
    // the cached path of the layer gives the same again
    let y_cached = b
        .forward_sites(&a.forward_sites(&feats, &sites).unwrap(), &sites)
        .unwrap();
    assert!(y_shared.equal(&y_cached));
    // sites, rulebooks and cells can move to another thread (a pipeline stage's worker)
    fn assert_send<T: Send>() {}
    assert_send::<Sites>();
    assert_send::<Rulebook>();
    assert_send::<Cells>();
    // and a second kernel size adds a second cache entry
    sites.rulebook(5, 1).unwrap();
    assert_eq!(sites.cached_rulebooks(), 2);
}

/// Plain-loop cells: BTreeMap over floor(coord / s) in lexicographic order.
fn naive_cells(coords: &[[i64; 3]], s: [i64; 3]) -> (Vec<[i64; 3]>, Vec<i64>) {
    let mut map: BTreeMap<[i64; 3], Vec<usize>> = BTreeMap::new();
    for (i, c) in coords.iter().enumerate() {
        map.entry([c[0] / s[0], c[1] / s[1], c[2] / s[2]])
            .or_default()
            .push(i);
    }
    let cells: Vec<[i64; 3]> = map.keys().copied().collect();
    let mut site_cell = vec![0i64; coords.len()];
    for (ci, members) in map.values().enumerate() {
        for &m in members {
            site_cell[m] = ci as i64;
        }
    }
    (cells, site_cell)
}

#[test]
fn scatter_mean_and_max_against_plain_loops() {
    let mut rng = Rng(17);
    for device in devices() {
        for (grid, n, s) in [
            ([8, 8, 8], 200, [2, 2, 2]),
            ([7, 5, 3], 60, [2, 3, 1]),
            ([16, 8, 8], 400, [6, 6, 6]),
            ([9, 9, 9], 1, [4, 4, 4]),
            ([4, 4, 4], 64, [1, 1, 1]),
        ] {
            let coords = random_coords(&mut rng, grid, n, n >= 8);
            let sites = Sites::new(&coords_tensor(&coords).to_device(device), grid).unwrap();
            let cells = Cells::new(&sites, s).unwrap();
            let (naive, site_cell) = naive_cells(&coords, s);
            let m = naive.len();
            assert_eq!(cells.len(), m as i64);
            assert_eq!(cells.grid(), [0, 1, 2].map(|a| (grid[a] + s[a] - 1) / s[a]));
            let got: Vec<i64> =
                Vec::try_from(cells.coords().flatten(0, -1).to_device(Device::Cpu)).unwrap();
            assert_eq!(
                got,
                naive.iter().flatten().copied().collect::<Vec<_>>(),
                "cell order"
            );
            assert_eq!(Vec::<i64>::try_from(cells.site_cell()).unwrap(), site_cell);

            let c = 5usize;
            let f = rng.floats(n * c);
            let ft = Tensor::from_slice(&f)
                .reshape([n as i64, c as i64])
                .to_device(device);
            let mut sum = vec![0f64; m * c];
            let mut cnt = vec![0f64; m];
            let mut max = vec![f32::NEG_INFINITY; m * c];
            for i in 0..n {
                let ci = site_cell[i] as usize;
                cnt[ci] += 1.0;
                for ch in 0..c {
                    sum[ci * c + ch] += f[i * c + ch] as f64;
                    max[ci * c + ch] = max[ci * c + ch].max(f[i * c + ch]);
                }
            }
            let mean: Vec<f64> = (0..m * c).map(|j| sum[j] / cnt[j / c]).collect();
            let mean_t = Tensor::from_slice(&mean).reshape([m as i64, c as i64]);
            assert_close(
                &cells.scatter_mean(&ft).unwrap(),
                &mean_t,
                1e-6,
                "scatter_mean",
            );
            let max_t = Tensor::from_slice(&max).reshape([m as i64, c as i64]);
            assert!(
                cells
                    .scatter_max(&ft)
                    .unwrap()
                    .to_device(Device::Cpu)
                    .equal(&max_t),
                "scatter_max is exact"
            );
            let sum_t = Tensor::from_slice(&sum).reshape([m as i64, c as i64]);
            assert_close(
                &cells.scatter_sum(&ft).unwrap(),
                &sum_t,
                1e-6,
                "scatter_sum",
            );
            // gather back: each site gets its cell's row
            let back = cells.gather(&max_t.to_device(device)).unwrap();
            let expect: Vec<f32> = (0..n * c)
                .map(|j| max[site_cell[j / c] as usize * c + j % c])
                .collect();
            assert_eq!(
                Vec::<f32>::try_from(back.flatten(0, -1).to_device(Device::Cpu)).unwrap(),
                expect
            );
            // the cells as sites on the cell grid
            let cs = cells.sites().unwrap();
            assert_eq!((cs.len(), cs.grid()), (m as i64, cells.grid()));
            // deterministic: the same twice, bit for bit
            assert!(
                cells
                    .scatter_mean(&ft)
                    .unwrap()
                    .equal(&cells.scatter_mean(&ft).unwrap())
            );
        }
    }
    // zero sites
    let empty = Sites::new(
        &Tensor::zeros([0, 3], (Kind::Int64, Device::Cpu)),
        [4, 4, 4],
    )
    .unwrap();
    let cells = Cells::cubic(&empty, 2).unwrap();
    assert!(cells.is_empty());
    let f = Tensor::zeros([0, 3], (Kind::Float, Device::Cpu));
    assert_eq!(cells.scatter_mean(&f).unwrap().size(), [0, 3]);
    assert_eq!(cells.scatter_max(&f).unwrap().size(), [0, 3]);
    assert_eq!(cells.gather(&f).unwrap().size(), [0, 3]);
}

#[test]
fn lookup_find_dense_round_trip_and_mask() {
    let mut rng = Rng(23);
    let grid = [5, 4, 6];
    let coords = random_coords(&mut rng, grid, 50, true);
    for lookup in [Lookup::Dense, Lookup::Sorted] {
        let sites = Sites::with_lookup(&coords_tensor(&coords), grid, lookup).unwrap();
        // every voxel of the grid plus some outside it
        let mut queries = Vec::new();
        let mut expect = Vec::new();
        for x in -1..=grid[0] {
            for y in -1..=grid[1] {
                for z in -1..=grid[2] {
                    let q = [x, y, z];
                    queries.push(q);
                    expect.push(coords.iter().position(|c| *c == q).map_or(-1, |p| p as i64));
                }
            }
        }
        let found = sites.find(&coords_tensor(&queries)).unwrap();
        assert_eq!(Vec::<i64>::try_from(&found).unwrap(), expect, "{lookup:?}");
    }
    let sites = Sites::new(&coords_tensor(&coords), grid).unwrap();
    assert_eq!(sites.lookup(), Lookup::Dense);
    assert_eq!(sites.lookup_bytes(), 8 * 5 * 4 * 6);
    let f = Tensor::from_slice(&rng.floats(50 * 2)).reshape([50, 2]);
    let dense = sites.to_dense(&f).unwrap();
    assert_eq!(dense.size(), [2, 5, 4, 6]);
    let c = coords[7];
    assert_eq!(
        dense.double_value(&[1, c[0], c[1], c[2]]),
        f.double_value(&[7, 1])
    );
    assert_eq!(
        dense.abs().sum(Kind::Double).double_value(&[]),
        f.abs().sum(Kind::Double).double_value(&[])
    );
    assert!(sites.from_dense(&dense).unwrap().equal(&f));
    // from_mask: lexicographic order
    let mask = dense.select(0, 0).ne(0);
    let from_mask = Sites::from_mask(&mask).unwrap();
    let mut sorted = coords.clone();
    sorted.sort();
    assert_eq!(
        Vec::<i64>::try_from(from_mask.coords().flatten(0, -1)).unwrap(),
        sorted.iter().flatten().copied().collect::<Vec<_>>()
    );
    // a large grid picks the sorted keys automatically
    let big = Sites::new(
        &coords_tensor(&[[0, 0, 0], [1023, 1023, 31]]),
        [1024, 1024, 32],
    )
    .unwrap();
    assert_eq!(big.lookup(), Lookup::Sorted);
}

#[test]
fn batch_norm_over_sites_in_eval_mode() {
    let vs = nn::VarStore::new(Device::Cpu);
    let bn = site_batch_norm(vs.root() / "layers_in" / "1", 4);
    let names: Vec<String> = {
        let mut v: Vec<String> = vs.variables().into_keys().collect();
        v.sort();
        v
    };
    assert_eq!(
        names,
        ["bias", "running_mean", "running_var", "weight"].map(|n| format!("layers_in.1.{n}"))
    );
    let x = Tensor::from_slice(&[1f32, 2., 3., 4., -1., 0., 1., 2.]).reshape([2, 4]);
    // fresh statistics (mean 0, var 1, weight 1, bias 0): x / sqrt(1 + 1e-5)
    let y = bn.forward_t(&x, false);
    assert_close(&y, &(&x / (1.0f64 + 1e-5).sqrt()), 1e-6, "eval batch norm");
    assert_eq!(
        bn.forward_t(&Tensor::zeros([0, 4], (Kind::Float, Device::Cpu)), false)
            .size(),
        [0, 4]
    );
}

#[test]
fn variables_carry_the_released_key_names() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sparse.safetensors");
    let key = "conv_block.spconv_layers.0.layers_in.0.weight";
    let w = Tensor::from_slice(&Rng(1).floats(16 * 16)).reshape([16, 1, 1, 1, 16]);
    let w3 = Tensor::from_slice(&Rng(2).floats(16 * 27 * 16)).reshape([16, 3, 3, 3, 16]);
    Tensor::write_safetensors(
        &[
            (key, &w),
            ("conv_block.spconv_layers.0.layers.0.weight", &w3),
        ],
        &path,
    )
    .unwrap();
    let mut vs = nn::VarStore::new(Device::Cpu);
    let block = vs.root() / "conv_block" / "spconv_layers" / "0";
    let one = SubMConv3d::new(
        &(&block / "layers_in" / "0"),
        16,
        16,
        1,
        SubMConvConfig::new(OneByOne::AsReleased),
    )
    .unwrap();
    let three = SubMConv3d::new(
        &(&block / "layers" / "0"),
        16,
        16,
        3,
        SubMConvConfig::new(OneByOne::AsReleased),
    )
    .unwrap();
    let mut names: Vec<String> = vs.variables().into_keys().collect();
    names.sort();
    assert_eq!(
        names,
        vec![
            "conv_block.spconv_layers.0.layers.0.weight".to_string(),
            key.to_string()
        ]
    );
    vs.load(&path).unwrap();
    assert!(one.weight.equal(&w));
    assert!(three.weight.equal(&w3));
    assert_eq!(one.weight.size(), [16, 1, 1, 1, 16]);
}

fn expect_err<T: std::fmt::Debug>(r: Result<T, ModelError>, needles: &[&str]) {
    let e = r.expect_err("expected an error").to_string();
    for n in needles {
        assert!(e.contains(n), "error `{e}` lacks `{n}`");
    }
}

#[test]
fn bad_coordinates_are_refused_by_name() {
    let c = |v: &[i64]| Tensor::from_slice(v).reshape([-1, 3]);
    for lookup in [Lookup::Auto, Lookup::Dense, Lookup::Sorted] {
        expect_err(
            Sites::with_lookup(&c(&[0, 0, 0, 1, 4, 2]), [4, 4, 4], lookup),
            &[
                "coords",
                "site 1",
                "[1, 4, 2]",
                "outside the grid [4, 4, 4]",
            ],
        );
        expect_err(
            Sites::with_lookup(&c(&[0, 0, 0, 1, 1, 1, 2, -1, 0]), [4, 4, 4], lookup),
            &["site 2", "[2, -1, 0]", "outside"],
        );
        expect_err(
            Sites::with_lookup(&c(&[0, 1, 2, 3, 3, 3, 1, 1, 1, 3, 3, 3]), [4, 4, 4], lookup),
            &["coords", "duplicate coordinate [3, 3, 3]", "sites 1 and 3"],
        );
    }
    expect_err(
        Sites::new(&c(&[0, 0, 0]).to_kind(Kind::Float), [4, 4, 4]),
        &["coords", "int64", "Float"],
    );
    expect_err(
        Sites::new(&c(&[0, 0, 0]).to_kind(Kind::Int), [4, 4, 4]),
        &["coords", "int64", "Int"],
    );
    expect_err(
        Sites::new(
            &Tensor::from_slice(&[0i64, 0, 0, 1]).reshape([2, 2]),
            [4, 4, 4],
        ),
        &["coords", "[N, 3]", "[2, 2]"],
    );
    expect_err(
        Sites::new(&Tensor::from_slice(&[0i64, 0, 0]), [4, 4, 4]),
        &["coords", "[3]"],
    );
    expect_err(
        Sites::new(&c(&[0, 0, 0]), [4, 0, 4]),
        &["grid", "[4, 0, 4]"],
    );
    expect_err(
        Sites::from_mask(&Tensor::ones([2, 2], (Kind::Bool, Device::Cpu))),
        &["mask", "[G0, G1, G2]"],
    );
}

#[test]
fn bad_conv_inputs_are_refused_by_name() {
    let coords = Tensor::from_slice(&[0i64, 0, 0, 1, 1, 1, 2, 2, 2]).reshape([3, 3]);
    let sites = Sites::new(&coords, [3, 3, 3]).unwrap();
    let rb = sites.rulebook(3, 1).unwrap();
    let f = Tensor::ones([3, 4], (Kind::Float, Device::Cpu));
    // weight whose C_in does not match the features, or a kernel other than the rulebook's
    let w = Tensor::ones([2, 3, 3, 3, 5], (Kind::Float, Device::Cpu));
    expect_err(
        subm_conv3d(&f, &w, None, &rb, OneByOne::Standard),
        &["weight", "[C_out, 3, 3, 3, 4]", "[2, 3, 3, 3, 5]"],
    );
    let w1 = Tensor::ones([2, 1, 1, 1, 4], (Kind::Float, Device::Cpu));
    expect_err(
        subm_conv3d(&f, &w1, None, &rb, OneByOne::Standard),
        &["weight", "kernel 3"],
    );
    let w = Tensor::ones([2, 3, 3, 3, 4], (Kind::Float, Device::Cpu));
    expect_err(
        subm_conv3d(&f, &w.to_kind(Kind::Double), None, &rb, OneByOne::Standard),
        &["weight", "Double", "Float"],
    );
    expect_err(
        subm_conv3d(
            &f,
            &w,
            Some(&Tensor::ones([3], (Kind::Float, Device::Cpu))),
            &rb,
            OneByOne::Standard,
        ),
        &["bias", "[2]", "[3]"],
    );
    // features whose row count differs from the sites, or not floating point
    expect_err(
        subm_conv3d(&f.narrow(0, 0, 2), &w, None, &rb, OneByOne::Standard),
        &["features", "[3, C]", "[2, 4]"],
    );
    expect_err(
        subm_conv3d(&f.to_kind(Kind::Int64), &w, None, &rb, OneByOne::Standard),
        &["features", "floating point", "Int64"],
    );
    // layers: feature width, rulebook kernel / dilation, bad construction
    let vs = nn::VarStore::new(Device::Cpu);
    let conv =
        SubMConv3d::new(&vs.root(), 6, 2, 3, SubMConvConfig::new(OneByOne::Standard)).unwrap();
    expect_err(
        conv.forward(&f, &rb),
        &["weight", "[2, 3, 3, 3, 6]", "C_in 4"],
    );
    let f6 = Tensor::ones([3, 6], (Kind::Float, Device::Cpu));
    expect_err(
        conv.forward(&f6, &sites.rulebook(1, 1).unwrap()),
        &["weight", "kernel 1"],
    );
    expect_err(
        conv.forward(&f6, &sites.rulebook(3, 2).unwrap()),
        &["rulebook", "dilation 2", "dilation 1"],
    );
    assert_eq!(conv.forward(&f6, &rb).unwrap().size(), [3, 2]);
    expect_err(
        SubMConv3d::new(&vs.root(), 6, 2, 4, SubMConvConfig::new(OneByOne::Standard)),
        &["kernel", "odd", "4"],
    );
    expect_err(
        SubMConv3d::new(&vs.root(), 0, 2, 3, SubMConvConfig::new(OneByOne::Standard)),
        &["channels", "C_in 0"],
    );
    expect_err(
        SubMConv3d::new(
            &vs.root(),
            2,
            2,
            3,
            SubMConvConfig::new(OneByOne::Standard).with_dilation(0),
        ),
        &["dilation", "0"],
    );
    expect_err(Rulebook::build(&sites, 2, 1), &["kernel", "odd", "2"]);
    expect_err(Rulebook::build(&sites, 33, 1), &["kernel", "1..=31", "33"]);
    expect_err(sites.rulebook(3, 1 << 20), &["dilation", "1048576"]);
    expect_err(sites.rulebook(3, 0), &["dilation", "0"]);
    // cells
    let cells = Cells::cubic(&sites, 2).unwrap();
    expect_err(
        cells.scatter_mean(&f.narrow(0, 0, 1)),
        &["features", "[3, C]", "[1, 4]"],
    );
    expect_err(cells.gather(&f), &["cell features", "[2, C]", "[3, 4]"]);
    expect_err(Cells::new(&sites, [2, 0, 2]), &["cell_size", "[2, 0, 2]"]);
    // dense helpers
    expect_err(sites.to_dense(&f.narrow(0, 0, 2)), &["features", "[3, C]"]);
    expect_err(
        sites.from_dense(&Tensor::zeros([2, 3, 3, 4], (Kind::Float, Device::Cpu))),
        &["dense", "[C, 3, 3, 3]"],
    );
}
