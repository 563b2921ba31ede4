//! Times the sparse module on the released network's sizes: the depth branch's sparse
//! blocks (about 100 k active sites of the 256 x 256 x 32 point grid, 16 channels) and SGB
//! (about 5 k seeds of the 128 x 128 x 16 half grid, 128 channels). Sites are a synthetic
//! street scene (a ground surface one or two voxels thick, walls, boxes), truncated along
//! axis 0 to the wanted count, so each site has surface-like neighbourhoods (the average
//! number of neighbours per site is printed). Reports the median and minimum wall time of
//! `repeats` runs (after one warm-up) and the process CPU time per run, for the sites'
//! lookup, the k = 3 rulebook and one SubMConv3d (k = 3 and k = 1, no autograd), with 1 and 2
//! libtorch threads.
//!
//! Run: `cargo run --release -p proood-model --example time_sparse [repeats]
//! [--sites 100000] [--seeds 5000] [--threads 1,2] [--cuda]`.

use std::collections::HashSet;
use std::time::Instant;

use proood_model::sparse::{OneByOne, Rulebook, Sites, SubMConv3d, SubMConvConfig};
use tch::nn;
use tch::{Device, Kind, Tensor};

/// A small deterministic generator (splitmix64).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: i64) -> i64 {
        (self.next() % n as u64) as i64
    }
}

/// A street-like scene on `grid` (axis 0 forward, 1 sideways, 2 up), truncated to the first
/// `n` sites in flat-key order (a prefix along axis 0).
fn scene(grid: [i64; 3], n: usize, seed: u64) -> Vec<[i64; 3]> {
    let [gx, gy, gz] = grid;
    let mut rng = Rng(seed);
    let mut set: HashSet<[i64; 3]> = HashSet::new();
    let ground = |x: i64, y: i64| -> i64 {
        let h = gz as f64 * (0.2 + 0.04 * (x as f64 / 23.0).sin() + 0.03 * (y as f64 / 17.0).cos());
        (h as i64).clamp(0, gz - 1)
    };
    for x in 0..gx {
        for y in 0..gy {
            let z = ground(x, y);
            set.insert([x, y, z]);
            if rng.below(3) == 0 && z + 1 < gz {
                set.insert([x, y, z + 1]);
            }
        }
    }
    // walls along both sides
    for y in [gy / 8, gy - gy / 8] {
        for x in 0..gx {
            for z in ground(x, y)..gz * 7 / 8 {
                set.insert([x, y, z]);
            }
        }
    }
    // boxes (cars, poles): their four sides and top
    for _ in 0..(gx * gy / 1500) {
        let (x0, y0) = (rng.below(gx - 12), rng.below(gy - 8));
        let (lx, ly, lz) = (
            4 + rng.below(gx / 24 + 1),
            3 + rng.below(gy / 40 + 1),
            2 + rng.below(gz / 4),
        );
        let z0 = ground(x0, y0);
        for x in x0..(x0 + lx).min(gx) {
            for y in y0..(y0 + ly).min(gy) {
                for z in z0..(z0 + lz).min(gz) {
                    let side = x == x0
                        || x == x0 + lx - 1
                        || y == y0
                        || y == y0 + ly - 1
                        || z == z0 + lz - 1;
                    if side {
                        set.insert([x, y, z]);
                    }
                }
            }
        }
    }
    let mut v: Vec<[i64; 3]> = set.into_iter().collect();
    v.sort();
    v.truncate(n);
    v
}

/// Process CPU time (user + system) in seconds, from /proc/self/stat (10 ms resolution); 0
/// when unavailable. Printed beside wall time because the measuring machine may be shared.
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    let Some(rest) = stat.rsplit(')').next() else {
        return 0.0;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

/// Wall-clock median and minimum (ms) of `repeats` runs after one warm-up, and the process
/// CPU time per run (ms).
struct Timing {
    median: f64,
    min: f64,
    cpu: f64,
}

impl std::fmt::Display for Timing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:.1} ms (min {:.1}, cpu {:.1})",
            self.median, self.min, self.cpu
        )
    }
}

fn time(repeats: usize, mut f: impl FnMut()) -> Timing {
    f();
    let cpu0 = cpu_seconds();
    let mut t: Vec<f64> = (0..repeats)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    let cpu = (cpu_seconds() - cpu0) * 1e3 / repeats as f64;
    t.sort_by(|a, b| a.total_cmp(b));
    Timing {
        median: t[t.len() / 2],
        min: t[0],
        cpu,
    }
}

fn sync(device: Device) {
    if let Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
}

struct Setting {
    name: &'static str,
    grid: [i64; 3],
    n: usize,
    channels: i64,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let repeats: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(5);
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
    };
    let n_sites: usize = flag("--sites")
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    let n_seeds: usize = flag("--seeds")
        .and_then(|s| s.parse().ok())
        .unwrap_or(5_000);
    let threads: Vec<i32> = flag("--threads")
        .map(|s| s.split(',').filter_map(|t| t.parse().ok()).collect())
        .unwrap_or_else(|| vec![1, 2]);
    let device = if args.iter().any(|a| a == "--cuda") {
        Device::Cuda(0)
    } else {
        Device::Cpu
    };
    let settings = [
        Setting {
            name: "depth branch",
            grid: [256, 256, 32],
            n: n_sites,
            channels: 16,
        },
        Setting {
            name: "SGB seeds",
            grid: [128, 128, 16],
            n: n_seeds,
            channels: 128,
        },
    ];
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "device {device:?}, median of {repeats} runs after one warm-up, no autograd; load average {}",
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    for s in &settings {
        let coords = scene(s.grid, s.n, 7);
        let flat: Vec<i64> = coords.iter().flatten().copied().collect();
        let coords_t = Tensor::from_slice(&flat)
            .reshape([coords.len() as i64, 3])
            .to_device(device);
        let sites = Sites::new(&coords_t, s.grid)?;
        let rb = Rulebook::build(&sites, 3, 1)?;
        let n = sites.len();
        println!(
            "\n{}: {} sites on {:?}, {} channels; k=3 pairs {} ({:.1} neighbours per site incl. itself), \
             lookup {:.1} MiB, rulebook indices {:.1} MiB",
            s.name,
            n,
            s.grid,
            s.channels,
            rb.total_pairs(),
            rb.total_pairs() as f64 / n as f64,
            sites.lookup_bytes() as f64 / (1 << 20) as f64,
            rb.index_bytes() as f64 / (1 << 20) as f64,
        );
        let vs = nn::VarStore::new(device);
        let c = s.channels;
        let conv3 = SubMConv3d::new(
            &(vs.root() / "k3"),
            c,
            c,
            3,
            SubMConvConfig::new(OneByOne::AsReleased),
        )?;
        let conv1 = SubMConv3d::new(
            &(vs.root() / "k1"),
            c,
            c,
            1,
            SubMConvConfig::new(OneByOne::AsReleased),
        )?;
        let rb1 = sites.rulebook(1, 1)?;
        let feats = Tensor::randn([n, c], (Kind::Float, device));
        for &t in &threads {
            tch::set_num_threads(t);
            let sites_ms = time(repeats, || {
                let _ = Sites::new(&coords_t, s.grid).unwrap();
                sync(device);
            });
            let rb_ms = time(repeats, || {
                let _ = Rulebook::build(&sites, 3, 1).unwrap();
                sync(device);
            });
            let (k3_ms, k1_ms) = tch::no_grad(|| {
                let k3 = time(repeats, || {
                    let _ = conv3.forward(&feats, &rb).unwrap();
                    sync(device);
                });
                let k1 = time(repeats, || {
                    let _ = conv1.forward(&feats, &rb1).unwrap();
                    sync(device);
                });
                (k3, k1)
            });
            println!("  threads {t}:");
            println!("    Sites::new           {sites_ms}");
            println!("    rulebook k=3         {rb_ms}");
            println!("    SubMConv3d k=3 {c}->{c} {k3_ms}");
            println!("    SubMConv3d k=1 {c}->{c} {k1_ms}");
        }
    }
    Ok(())
}
