//! Seconds a frame of the matcher and of each of its steps on a textured pair of the given
//! size: `cargo run --release -p proood-stereo --example bench -- [W H D THREADS REPS]`
//! (default 1226 370 160 2 5: KITTI's size, and the range the depth stage searches there
//! for its default nearest depth of 2.5 m). The work hardly depends on the picture (every
//! pixel and disparity is aggregated), so a synthetic texture measures what a camera pair
//! costs. Wall seconds are the best of REPS; CPU seconds (all threads, from
//! `/proc/self/stat`, 10 ms ticks) the mean, which says what a step costs when other work
//! shares the cores.

use std::time::Instant;

use proood_stereo::{GrayImage, Matcher, Params, aggregate, census, cost, select};

/// User + system CPU seconds of this process so far; 0 where `/proc` cannot be read.
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    let Some((_, rest)) = stat.rsplit_once(')') else {
        return 0.0;
    };
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    (tick(11) + tick(12)) / 100.0
}

/// Best wall seconds and mean CPU seconds of `reps` calls of `f`.
fn measure(reps: usize, f: &mut dyn FnMut()) -> (f64, f64) {
    let mut best = f64::MAX;
    let cpu0 = cpu_seconds();
    for _ in 0..reps {
        let t = Instant::now();
        f();
        best = best.min(t.elapsed().as_secs_f64());
    }
    (best, (cpu_seconds() - cpu0) / reps as f64)
}

fn main() {
    let a: Vec<usize> = std::env::args()
        .skip(1)
        .map(|s| s.parse().expect("numbers: W H D THREADS REPS"))
        .collect();
    let get = |i: usize, d: usize| a.get(i).copied().unwrap_or(d);
    let (w, h, d_n, threads, reps) = (
        get(0, 1226),
        get(1, 370),
        get(2, 160),
        get(3, 2),
        get(4, 5).max(1),
    );
    let tex = |x: usize, y: usize| (((x as u64 * 2_654_435_761) ^ (y as u64 * 40_503)) % 251) as u8;
    let left = GrayImage::new(w, h, (0..w * h).map(|i| tex(i % w, i / w)).collect()).unwrap();
    let right = GrayImage::new(
        w,
        h,
        (0..w * h)
            .map(|i| tex((i % w + 20).min(w - 1), i / w))
            .collect(),
    )
    .unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let params = Params::for_image(d_n, w, h);
    pool.install(|| {
        let mut m = Matcher::new(params.clone()).unwrap();
        let _ = m.disparity(&left, &right).unwrap();
        let (wall, cpu) = measure(reps, &mut || {
            let _ = m.disparity(&left, &right).unwrap();
        });
        println!("{w}x{h}, {d_n} disparities, {threads} threads: {wall:.3} s a pair (best of {reps}), {cpu:.3} CPU s");
        // The steps on their own, on the matcher's inputs (the 3 x 3 means).
        let (left, right) = (left.mean3(), right.mean3());
        let n = w * h;
        let (mut cl, mut cr) = (vec![0u64; n], vec![0u64; n]);
        let mut c = vec![0u8; n * d_n];
        let mut s = vec![0i16; n * d_n];
        let mut out = vec![0f32; n];
        let step = |name: &str, f: &mut dyn FnMut()| {
            let (wall, cpu) = measure(reps, f);
            println!("  {name}: {wall:.3} s, {cpu:.3} CPU s");
        };
        step("census (both images)", &mut || {
            census::census(&left, &mut cl);
            census::census(&right, &mut cr);
        });
        step("cost volume", &mut || cost::cost_volume(&cl, &cr, w, d_n, &mut c));
        step("aggregation, 8 paths", &mut || aggregate::aggregate(&c, &left, d_n, aggregate::Penalties::of(&params), &mut s));
        step("selection + sub-pixel + left-right", &mut || select::select(&s, &left, &right, &params, &mut out));
        let selected = out.clone();
        step("median of valid disparities", &mut || {
            out.copy_from_slice(&selected);
            select::median(&mut out, w, h, params.median_radius);
        });
        let filtered = out.clone();
        step("speckle filter", &mut || {
            out.copy_from_slice(&filtered);
            select::remove_speckles(&mut out, w, h, params.speckle_size, params.speckle_max_diff);
        });
    });
}
