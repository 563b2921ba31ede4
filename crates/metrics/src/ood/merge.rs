//! k-way merge of sorted runs: entries with the same key (the same score, from different
//! frames or shards) are summed into one entry, so the output is again a sorted run.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use super::run::RunReader;
use crate::error::{MetricsError, Result};

/// Streams the union of `readers` in key order to `sink`, summing counts of equal keys.
pub(crate) fn merge_runs(
    readers: &mut [RunReader<'_>],
    stride: usize,
    mut sink: impl FnMut(u32, &[u64]) -> Result<()>,
) -> Result<()> {
    if let [only] = readers {
        only.advance()?;
        while !only.done {
            sink(only.key, &only.counts)?;
            only.advance()?;
        }
        return Ok(());
    }
    let mut heap = BinaryHeap::with_capacity(readers.len());
    for (i, r) in readers.iter_mut().enumerate() {
        r.advance()?;
        if !r.done {
            heap.push(Reverse((r.key, i)));
        }
    }
    let mut sum = vec![0u64; stride];
    let mut group: Vec<usize> = Vec::with_capacity(readers.len());
    while let Some(Reverse((key, first))) = heap.pop() {
        sum.copy_from_slice(&readers[first].counts);
        group.clear();
        group.push(first);
        while let Some(&Reverse((k, j))) = heap.peek() {
            if k != key {
                break;
            }
            heap.pop();
            for (s, &c) in sum.iter_mut().zip(&readers[j].counts) {
                *s = s.checked_add(c).ok_or(MetricsError::Overflow {
                    what: "score entry counts",
                })?;
            }
            group.push(j);
        }
        sink(key, &sum)?;
        for &j in &group {
            let r = &mut readers[j];
            r.advance()?;
            if !r.done {
                heap.push(Reverse((r.key, j)));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::run::{EntryEncoder, MemRun};
    use super::*;

    fn run(entries: &[(u32, [u64; 2])]) -> MemRun {
        let mut m = MemRun::default();
        let mut e = EntryEncoder::new(2);
        for (k, c) in entries {
            e.push(&mut m.bytes, *k, c);
            m.entries += 1;
        }
        m
    }

    #[test]
    fn equal_keys_are_summed() {
        let a = run(&[(1, [1, 0]), (5, [0, 2]), (9, [1, 1])]);
        let b = run(&[(5, [3, 0]), (6, [0, 1])]);
        let c = run(&[(0, [0, 1]), (9, [2, 0])]);
        let mut readers: Vec<RunReader> =
            [&a, &b, &c].iter().map(|r| RunReader::mem(r, 2)).collect();
        let mut out = Vec::new();
        merge_runs(&mut readers, 2, |k, c| {
            out.push((k, [c[0], c[1]]));
            Ok(())
        })
        .unwrap();
        assert_eq!(
            out,
            [
                (0, [0, 1]),
                (1, [1, 0]),
                (5, [3, 2]),
                (6, [0, 1]),
                (9, [3, 1])
            ]
        );
    }
}
