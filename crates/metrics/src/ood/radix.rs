//! LSD radix sort of tagged score keys: u64 values holding a 32-bit key in bits 8..40 above
//! an 8-bit voxel category. Sorting is by key only (the order of categories inside a tie
//! group does not matter). Four 8-bit passes; a pass whose digit is the same for every value
//! (common for the high bytes of scores in a narrow range) is skipped.

/// Sorts `data` by its key bits using `tmp` (same length) as scratch. Returns true when the
/// sorted values ended up in `tmp`, false when they are in `data`.
pub(crate) fn sort_tagged(data: &mut [u64], tmp: &mut [u64]) -> bool {
    let n = data.len();
    debug_assert_eq!(tmp.len(), n);
    let mut hist = [[0usize; 256]; 4];
    for &v in data.iter() {
        for (p, h) in hist.iter_mut().enumerate() {
            h[digit(v, p)] += 1;
        }
    }
    let mut in_tmp = false;
    for (p, h) in hist.iter().enumerate() {
        if h.contains(&n) {
            continue;
        }
        let mut offsets = [0usize; 256];
        let mut sum = 0;
        for (o, &c) in offsets.iter_mut().zip(h.iter()) {
            *o = sum;
            sum += c;
        }
        if in_tmp {
            scatter(tmp, data, p, &mut offsets);
        } else {
            scatter(data, tmp, p, &mut offsets);
        }
        in_tmp = !in_tmp;
    }
    in_tmp
}

#[inline]
fn digit(v: u64, pass: usize) -> usize {
    ((v >> (8 + 8 * pass)) & 0xFF) as usize
}

fn scatter(src: &[u64], dst: &mut [u64], pass: usize, offsets: &mut [usize; 256]) {
    for &v in src {
        let d = digit(v, pass);
        dst[offsets[d]] = v;
        offsets[d] += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sorts_like_std_by_key() {
        let mut s = 12345u64;
        for n in [0usize, 1, 2, 17, 1000, 70_000] {
            for spread in [u32::MAX as u64, 1000, 1] {
                let mut data: Vec<u64> = (0..n)
                    .map(|_| {
                        s = s.wrapping_mul(6364136223846793005).wrapping_add(1);
                        let key = ((s >> 20) % spread.max(1) + 0x3F00_0000) & 0xFFFF_FFFF;
                        (key << 8) | (s >> 60)
                    })
                    .collect();
                let mut expected: Vec<u64> = data.iter().map(|v| v >> 8).collect();
                expected.sort_unstable();
                let mut tmp = vec![0u64; n];
                let sorted = if sort_tagged(&mut data, &mut tmp) {
                    tmp
                } else {
                    data
                };
                let keys: Vec<u64> = sorted.iter().map(|v| v >> 8).collect();
                assert_eq!(keys, expected);
            }
        }
    }
}
