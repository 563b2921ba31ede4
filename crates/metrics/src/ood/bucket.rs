//! Sorting, grouping and encoding one frame's tagged voxels, in parallel.
//!
//! The tags (`key << 8 | category`) are split into key ranges chosen from a sample (every
//! sampled quantile key gets a range of its own, so a huge tie group such as "every
//! predicted-empty voxel has the grid minimum" fills one range that needs no sorting),
//! scattered range-major with a parallel counting pass, then each range is radix-sorted,
//! grouped into tie groups and varint-encoded on its own. Concatenating the ranges only
//! re-encodes the first key delta of each. All of it is safe code: the scatter writes into
//! disjoint sub-slices split off the output buffer. The encoded run does not depend on the
//! number of threads.

use rayon::prelude::*;

use super::config::{Layout, MAX_STRIDE};
use super::radix::sort_tagged;
use super::run::{EntryEncoder, MemRun, put_varint};

/// Below this many tags (or on one thread) one sort of everything is cheaper than ranges.
const PARALLEL_MIN: usize = 1 << 16;
/// Key ranges (before isolating the quantile keys) per thread.
const RANGES_PER_THREAD: usize = 4;
/// Key ranges (before isolating the quantile keys) at least and at most; with the
/// quantile keys isolated there are at most 2 MAX_RANGES - 1 ranges, so a range id fits a byte.
const MIN_RANGES: usize = 8;
const MAX_RANGES: usize = 120;
/// Sampled keys per range.
const SAMPLES_PER_RANGE: usize = 16;

/// The encoded run of one frame and its count totals.
pub(crate) struct Encoded {
    pub run: MemRun,
    pub totals: Vec<u64>,
}

/// One key range, encoded on its own (its first entry stores the raw key).
struct Part {
    bytes: Vec<u8>,
    entries: u64,
    totals: Vec<u64>,
    first_key: u32,
    last_key: u32,
}

#[inline]
fn key_of(tag: u64) -> u32 {
    (tag >> 8) as u32
}

/// Sorts `tagged` (using `tmp`, same length, as scratch; both are left scrambled) and
/// returns the frame's run of tie groups.
pub(crate) fn sort_and_encode(
    tagged: &mut [u64],
    tmp: &mut [u64],
    range_ids: &mut Vec<u8>,
    layout: &Layout,
) -> Encoded {
    let n = tagged.len();
    let threads = rayon::current_num_threads();
    if n < PARALLEL_MIN || threads == 1 {
        let sorted: &[u64] = if sort_tagged(tagged, tmp) {
            tmp
        } else {
            tagged
        };
        return assemble(vec![encode_sorted(sorted, layout)], layout.stride);
    }

    // Range boundaries from sampled quantiles; each quantile key q gets [q, q + 1). Range r
    // covers [bounds[r - 1], bounds[r]).
    let targets = (threads * RANGES_PER_THREAD).clamp(MIN_RANGES, MAX_RANGES);
    let n_samples = (targets * SAMPLES_PER_RANGE).min(n);
    let mut sample: Vec<u32> = (0..n_samples)
        .map(|j| key_of(tagged[j * n / n_samples]))
        .collect();
    sample.sort_unstable();
    let mut bounds: Vec<u64> = Vec::with_capacity(2 * targets);
    for j in 1..targets {
        let q = sample[j * n_samples / targets] as u64;
        bounds.push(q);
        bounds.push(q + 1);
    }
    bounds.sort_unstable();
    bounds.dedup();
    let n_ranges = bounds.len() + 1;
    let range_of = |tag: u64| bounds.partition_point(|&b| b <= key_of(tag) as u64);
    // Ranges of a single key (every quantile key, so every heavy tie group): their voxels
    // are only counted by category, never moved or sorted.
    const NOT_SINGLE: usize = usize::MAX;
    let mut single_keys: Vec<u32> = Vec::new();
    let single_idx: Vec<usize> = (0..n_ranges)
        .map(|r| {
            if r > 0 && r < n_ranges - 1 && bounds[r] == bounds[r - 1] + 1 {
                single_keys.push(bounds[r - 1] as u32);
                single_keys.len() - 1
            } else {
                NOT_SINGLE
            }
        })
        .collect();
    let n_cats = layout.n_categories();

    // Count per (chunk, range), then split `tmp` into range-major, chunk-minor segments.
    let chunk = n.div_ceil(targets).max(4096);
    range_ids.resize(n, 0);
    let counts: Vec<(Vec<usize>, Vec<u64>)> = tagged
        .par_chunks(chunk)
        .zip(range_ids.par_chunks_mut(chunk))
        .map(|(c, ids)| {
            let mut h = vec![0usize; n_ranges];
            let mut cats = vec![0u64; single_keys.len() * n_cats];
            for (&t, id) in c.iter().zip(ids.iter_mut()) {
                let r = range_of(t);
                *id = r as u8;
                match single_idx[r] {
                    NOT_SINGLE => h[r] += 1,
                    s => cats[s * n_cats + (t as u8) as usize] += 1,
                }
            }
            (h, cats)
        })
        .collect();
    let n_chunks = counts.len();
    let mut segments: Vec<Vec<&mut [u64]>> = (0..n_chunks)
        .map(|_| Vec::with_capacity(n_ranges))
        .collect();
    let mut range_lens = vec![0usize; n_ranges];
    let mut rest: &mut [u64] = tmp;
    for (r, len_r) in range_lens.iter_mut().enumerate() {
        for (c, seg) in segments.iter_mut().enumerate() {
            let len = counts[c].0[r];
            let (head, tail) = std::mem::take(&mut rest).split_at_mut(len);
            seg.push(head);
            rest = tail;
            *len_r += len;
        }
    }
    tagged
        .par_chunks(chunk)
        .zip(range_ids.par_chunks(chunk))
        .zip(segments.into_par_iter())
        .for_each(|((src, ids), mut segs)| {
            let mut cursor = vec![0usize; n_ranges];
            for (&t, &r) in src.iter().zip(ids) {
                let r = r as usize;
                if single_idx[r] == NOT_SINGLE {
                    segs[r][cursor[r]] = t;
                    cursor[r] += 1;
                }
            }
        });

    // Sort and encode each range (the tags now sit in `tmp`, `tagged` is the scratch);
    // a single-key range becomes one entry from its category counts.
    let data = split_by(tmp, &range_lens);
    let scratch = split_by(tagged, &range_lens);
    let parts: Vec<Part> = data
        .into_par_iter()
        .zip(scratch)
        .enumerate()
        .map(|(r, (d, s))| match single_idx[r] {
            NOT_SINGLE => {
                let sorted: &[u64] = if sort_tagged(d, s) { s } else { d };
                encode_sorted(sorted, layout)
            }
            si => {
                let per_cat: Vec<u64> = (0..n_cats)
                    .map(|cat| counts.iter().map(|(_, cats)| cats[si * n_cats + cat]).sum())
                    .collect();
                encode_group(single_keys[si], &per_cat, layout)
            }
        })
        .collect();
    assemble(parts, layout.stride)
}

/// A part of at most one entry: the tie group `key` with `per_cat` voxels per category.
fn encode_group(key: u32, per_cat: &[u64], layout: &Layout) -> Part {
    let stride = layout.stride;
    let mut counts = vec![0u64; stride];
    for (cat, &k) in per_cat.iter().enumerate() {
        for &ix in layout.incs(cat as u8) {
            counts[ix as usize] += k;
        }
    }
    let mut part = Part {
        bytes: Vec::new(),
        entries: 0,
        totals: vec![0; stride],
        first_key: key,
        last_key: key,
    };
    if per_cat.iter().any(|&k| k > 0) {
        EntryEncoder::new(stride).push(&mut part.bytes, key, &counts);
        part.entries = 1;
        part.totals = counts;
    }
    part
}

fn split_by<'a>(mut buf: &'a mut [u64], lens: &[usize]) -> Vec<&'a mut [u64]> {
    let mut out = Vec::with_capacity(lens.len());
    for &len in lens {
        let (head, tail) = std::mem::take(&mut buf).split_at_mut(len);
        out.push(head);
        buf = tail;
    }
    out
}

/// Groups sorted tags into tie groups and encodes them.
fn encode_sorted(sorted: &[u64], layout: &Layout) -> Part {
    let stride = layout.stride;
    let mut part = Part {
        bytes: Vec::with_capacity(sorted.len().min(1 << 20) * 4 + 16),
        entries: 0,
        totals: vec![0; stride],
        first_key: sorted.first().map_or(0, |&t| key_of(t)),
        last_key: 0,
    };
    let mut enc = EntryEncoder::new(stride);
    let mut counts = [0u64; MAX_STRIDE];
    // Voxels per category within the current tie group, and which categories occur.
    let mut per_cat = vec![0u64; layout.n_categories()];
    let mut seen: Vec<u8> = Vec::with_capacity(per_cat.len());
    let mut i = 0;
    while i < sorted.len() {
        let key = key_of(sorted[i]);
        while i < sorted.len() && key_of(sorted[i]) == key {
            let cat = sorted[i] as u8;
            let c = &mut per_cat[cat as usize];
            if *c == 0 {
                seen.push(cat);
            }
            *c += 1;
            i += 1;
        }
        counts[..stride].fill(0);
        for &cat in &seen {
            let k = std::mem::take(&mut per_cat[cat as usize]);
            for &ix in layout.incs(cat) {
                counts[ix as usize] += k;
            }
        }
        seen.clear();
        enc.push(&mut part.bytes, key, &counts[..stride]);
        part.entries += 1;
        part.last_key = key;
        for (t, &c) in part.totals.iter_mut().zip(&counts[..stride]) {
            *t += c;
        }
    }
    part
}

/// Concatenates ranges in key order, turning each first raw key into a delta.
fn assemble(parts: Vec<Part>, stride: usize) -> Encoded {
    let total_bytes: usize = parts.iter().map(|p| p.bytes.len()).sum();
    let mut run = MemRun {
        bytes: Vec::with_capacity(total_bytes),
        entries: 0,
    };
    let mut totals = vec![0u64; stride];
    let mut prev: Option<u32> = None;
    for p in parts.into_iter().filter(|p| p.entries > 0) {
        match prev {
            None => run.bytes.extend_from_slice(&p.bytes),
            Some(prev_key) => {
                // The part starts with the varint of its raw first key.
                let raw_len = p
                    .bytes
                    .iter()
                    .position(|&b| b & 0x80 == 0)
                    .map_or(0, |i| i + 1);
                put_varint(&mut run.bytes, (p.first_key - prev_key) as u64);
                run.bytes.extend_from_slice(&p.bytes[raw_len..]);
            }
        }
        prev = Some(p.last_key);
        run.entries += p.entries;
        for (t, c) in totals.iter_mut().zip(&p.totals) {
            *t += c;
        }
    }
    Encoded { run, totals }
}

#[cfg(test)]
mod tests {
    use super::super::config::OodConfig;
    use super::*;

    #[test]
    fn parallel_ranges_encode_the_same_run() {
        let layout = Layout::new(&OodConfig::default());
        let mut s = 77u64;
        let n = 300_000;
        let tags: Vec<u64> = (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                // 60 % share one key (the "empty voxels at the minimum" group), rest spread.
                let key = if (s >> 60) < 10 {
                    0x4000_0000u64
                } else {
                    (s >> 33) & 0xFFFF_FFFF
                };
                let cat = layout.tag(0, ((s >> 20) % 4) as u8);
                (key << 8) | cat as u64
            })
            .collect();
        let sequential = {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .unwrap();
            let (mut a, mut b) = (tags.clone(), vec![0; n]);
            pool.install(|| sort_and_encode(&mut a, &mut b, &mut Vec::new(), &layout))
        };
        for threads in [2, 5, 40] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let (mut a, mut b) = (tags.clone(), vec![0; n]);
            let par = pool.install(|| sort_and_encode(&mut a, &mut b, &mut Vec::new(), &layout));
            assert_eq!(par.run.bytes, sequential.run.bytes, "{threads} threads");
            assert_eq!(par.run.entries, sequential.run.entries);
            assert_eq!(par.totals, sequential.totals);
        }
        assert_eq!(sequential.totals[0] + sequential.totals[1], n as u64);
    }
}
