//! Seconds a frame of the matcher and of each of its steps on a textured pair of the given
//! size: `cargo run --release -p proood-stereo --example bench -- [W H D THREADS REPS]`
//! (default 1226 370 144 2 5). The work does not depend on the picture (every pixel and
//! disparity is aggregated), so a synthetic texture measures what a camera pair costs.

use std::time::Instant;

use proood_stereo::{GrayImage, Matcher, Params, aggregate, census, cost, select};

fn main() {
    let a: Vec<usize> = std::env::args().skip(1).map(|s| s.parse().expect("numbers: W H D THREADS REPS")).collect();
    let get = |i: usize, d: usize| a.get(i).copied().unwrap_or(d);
    let (w, h, d_n, threads, reps) = (get(0, 1226), get(1, 370), get(2, 144), get(3, 2), get(4, 5));
    let tex = |x: usize, y: usize| (((x as u64 * 2_654_435_761) ^ (y as u64 * 40_503)) % 251) as u8;
    let left = GrayImage::new(w, h, (0..w * h).map(|i| tex(i % w, i / w)).collect()).unwrap();
    let right = GrayImage::new(w, h, (0..w * h).map(|i| tex((i % w + 20).min(w - 1), i / w)).collect()).unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    let params = Params::for_image(d_n, w, h);
    pool.install(|| {
        let mut m = Matcher::new(params.clone()).unwrap();
        let _ = m.disparity(&left, &right).unwrap();
        let mut best = f64::MAX;
        for _ in 0..reps {
            let t = Instant::now();
            let _ = m.disparity(&left, &right).unwrap();
            best = best.min(t.elapsed().as_secs_f64());
        }
        println!("{w}x{h}, {d_n} disparities, {threads} threads: {best:.3} s a pair (best of {reps})");
        // The steps on their own.
        let n = w * h;
        let (mut cl, mut cr) = (vec![0u64; n], vec![0u64; n]);
        let mut c = vec![0u8; n * d_n];
        let mut s = vec![0i16; n * d_n];
        let mut out = vec![0f32; n];
        let time = |name: &str, f: &mut dyn FnMut()| {
            let t = Instant::now();
            f();
            println!("  {name}: {:.3} s", t.elapsed().as_secs_f64());
        };
        time("census (both images)", &mut || {
            census::census(&left, &mut cl);
            census::census(&right, &mut cr);
        });
        time("cost volume", &mut || cost::cost_volume(&cl, &cr, w, d_n, &mut c));
        time("aggregation, 8 paths", &mut || aggregate::aggregate(&c, &left, d_n, aggregate::Penalties::of(&params), &mut s));
        time("selection + sub-pixel + left-right", &mut || select::select(&s, &left, &right, &params, &mut out));
        time("speckle filter", &mut || select::remove_speckles(&mut out, w, h, params.speckle_size, params.speckle_max_diff));
    });
}
