//! Stage replicas on the transports: an edge between a stage of `a` replicas and one of `b`
//! replicas is a set of lanes (one ordinary publisher / subscriber pair each), a [`Dealer`]
//! at each upstream replica and a [`Merger`] at each downstream replica.
//!
//! The rule that keeps frame order: every stage sends exactly one message for every message
//! it receives (a frame, a failed frame or end-of-stream), and the source one per frame, so
//! the `i`-th message of the stream is well defined at every edge. Message `i` is worked on by
//! replica `i mod n` of a stage of `n` replicas. So upstream replica `k` sends its `j`-th
//! message (message `k + j a` of the stream) to downstream replica `(k + j a) mod b`, and
//! downstream replica `r` takes its `l`-th message (message `r + l b`) from upstream replica
//! `(r + l b) mod a`: both ends agree without talking, and the merged stream is the dealt one
//! in its order. End-of-stream is sent on every lane of a dealer and taken once from every
//! lane of a merger, which hands it on once.
//!
//! With `a == b` every replica talks to its namesake only (one lane each); with `a == 1` or
//! `b == 1` it is a plain round-robin fan-out or fan-in. Lanes exist only between replicas
//! that exchange messages: `k` and `r` with `k = r (mod gcd(a, b))`.

use super::{LoanedMessage, Publisher, ReceivedMessage, Subscriber, TransportError};
use crate::message::MessageView;

/// Which replica of a stage of `count` replicas this is (`index < count`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Replica {
    /// 0-based.
    pub index: usize,
    /// Replicas of the stage (at least 1).
    pub count: usize,
}

impl Replica {
    /// The only replica of a stage that has one.
    pub const SINGLE: Replica = Replica { index: 0, count: 1 };
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 { a } else { gcd(b, a % b) }
}

/// The lanes `(upstream replica, downstream replica)` of an edge from a stage of `a` replicas
/// to one of `b`, in order (see the module docs).
pub fn lanes(a: usize, b: usize) -> Vec<(usize, usize)> {
    let g = gcd(a.max(1), b.max(1));
    let mut out = Vec::new();
    for k in 0..a.max(1) {
        for r in 0..b.max(1) {
            if k % g == r % g {
                out.push((k, r));
            }
        }
    }
    out
}

/// The downstream replica (of `b`) that upstream replica `k` (of `a`) sends its `j`-th
/// message to.
pub fn deal_target(k: usize, a: usize, b: usize, j: u64) -> usize {
    ((k as u64 + j * a as u64) % b as u64) as usize
}

/// The upstream replica (of `a`) that downstream replica `r` (of `b`) takes its `l`-th
/// message from.
pub fn merge_source(r: usize, a: usize, b: usize, l: u64) -> usize {
    ((r as u64 + l * b as u64) % a as u64) as usize
}

/// The name of lane `(k, r)` of edge `edge` from `a` to `b` replicas: the edge's own name
/// when both stages have one replica, else `<edge>.<k>-<r>`.
pub fn lane_name(edge: &str, a: usize, b: usize, (k, r): (usize, usize)) -> String {
    if a <= 1 && b <= 1 {
        edge.to_owned()
    } else {
        format!("{edge}.{k}-{r}")
    }
}

/// Both ends of every lane of an in-process edge from `a` to `b` replicas: per upstream
/// replica its `(downstream replica, publisher)`s, per downstream replica its
/// `(upstream replica, subscriber)`s, ready for [`Dealer::new`] and [`Merger::new`].
#[allow(clippy::type_complexity)]
pub fn inproc_lanes(
    edge: &str,
    a: usize,
    b: usize,
    config: &super::EdgeConfig,
) -> Result<
    (
        Vec<Vec<(usize, super::inproc::InprocPublisher)>>,
        Vec<Vec<(usize, super::inproc::InprocSubscriber)>>,
    ),
    TransportError,
> {
    let mut publishers: Vec<Vec<_>> = (0..a).map(|_| Vec::new()).collect();
    let mut subscribers: Vec<Vec<_>> = (0..b).map(|_| Vec::new()).collect();
    for (k, r) in lanes(a, b) {
        let (p, s) = super::inproc::channel(&lane_name(edge, a, b, (k, r)), config)?;
        publishers[k].push((r, p));
        subscribers[r].push((k, s));
    }
    Ok((publishers, subscribers))
}

fn is_end_of_stream(bytes: &[u8]) -> bool {
    MessageView::parse(bytes).is_ok_and(|v| v.is_end_of_stream())
}

/// The sending end of an upstream replica: one publisher per lane, by downstream replica.
pub struct Dealer<P: Publisher> {
    edge: String,
    me: Replica,
    downstream: usize,
    /// The publisher to each downstream replica this one has a lane to.
    lanes: Vec<Option<P>>,
    sent: u64,
}

impl<P: Publisher> Dealer<P> {
    /// The dealer of upstream replica `me` over an edge to a stage of `downstream` replicas;
    /// `lanes` are `(downstream replica, publisher)` for every lane of `me` (see [`lanes`]).
    pub fn new(
        edge: &str,
        me: Replica,
        downstream: usize,
        lanes: Vec<(usize, P)>,
    ) -> Result<Dealer<P>, TransportError> {
        let expected: Vec<usize> = self::lanes(me.count, downstream)
            .into_iter()
            .filter(|(k, _)| *k == me.index)
            .map(|(_, r)| r)
            .collect();
        let by_target = by_replica(edge, me, "to", downstream, &expected, lanes)?;
        Ok(Dealer {
            edge: edge.to_owned(),
            me,
            downstream,
            lanes: by_target,
            sent: 0,
        })
    }

    fn current(&mut self) -> Result<&mut P, TransportError> {
        let r = deal_target(self.me.index, self.me.count, self.downstream, self.sent);
        let edge = &self.edge;
        self.lanes[r]
            .as_mut()
            .ok_or_else(|| lane_error(edge, format!("no lane to replica {r}")))
    }
}

/// The ends of `me`'s lanes `(other replica, end)` indexed by the other stage's replica (of
/// `others`), checked to be exactly the lanes `expected` ("to" / "from" those replicas).
fn by_replica<T>(
    edge: &str,
    me: Replica,
    direction: &str,
    others: usize,
    expected: &[usize],
    lanes: Vec<(usize, T)>,
) -> Result<Vec<Option<T>>, TransportError> {
    let mut by: Vec<Option<T>> = (0..others).map(|_| None).collect();
    for (r, end) in lanes {
        if r >= others {
            return Err(lane_error(
                edge,
                format!("lane {direction} replica {r} of {others}"),
            ));
        }
        by[r] = Some(end);
    }
    let given: Vec<usize> = (0..others).filter(|r| by[*r].is_some()).collect();
    if expected != given {
        return Err(lane_error(
            edge,
            format!(
                "replica {} of {} needs lanes {direction} {expected:?}, was given {given:?}",
                me.index, me.count
            ),
        ));
    }
    Ok(by)
}

fn lane_error(edge: &str, problem: String) -> TransportError {
    TransportError::InvalidConfig {
        edge: edge.to_owned(),
        problem,
    }
}

impl<P: Publisher> Publisher for Dealer<P> {
    fn edge(&self) -> &str {
        &self.edge
    }

    fn connect(&mut self) -> Result<(), TransportError> {
        for p in self.lanes.iter_mut().flatten() {
            p.connect()?;
        }
        Ok(())
    }

    fn loan(&mut self, len: usize) -> Result<LoanedMessage, TransportError> {
        self.current()?.loan(len)
    }

    fn send(&mut self, message: LoanedMessage) -> Result<(), TransportError> {
        // End-of-stream is a small control message: every other lane gets a copy of it, so
        // each downstream replica sees the end.
        let eos = is_end_of_stream(&message).then(|| message.to_vec());
        let target = deal_target(self.me.index, self.me.count, self.downstream, self.sent);
        self.current()?.send(message)?;
        self.sent += 1;
        if let Some(bytes) = eos {
            for (r, lane) in self.lanes.iter_mut().enumerate() {
                let Some(p) = lane.as_mut().filter(|_| r != target) else {
                    continue;
                };
                let mut copy = p.loan(bytes.len())?;
                copy.copy_from_slice(&bytes);
                p.send(copy)?;
            }
        }
        Ok(())
    }

    fn in_flight(&self) -> usize {
        self.lanes.iter().flatten().map(|p| p.in_flight()).sum()
    }

    fn finish(&mut self) -> Result<(), TransportError> {
        for p in self.lanes.iter_mut().flatten() {
            p.finish()?;
        }
        Ok(())
    }
}

/// The receiving end of a downstream replica: one subscriber per lane, by upstream replica.
pub struct Merger<S: Subscriber> {
    edge: String,
    me: Replica,
    upstream: usize,
    lanes: Vec<Option<S>>,
    received: u64,
    ended: bool,
}

impl<S: Subscriber> Merger<S> {
    /// The merger of downstream replica `me` over an edge from a stage of `upstream`
    /// replicas; `lanes` are `(upstream replica, subscriber)` for every lane of `me`.
    pub fn new(
        edge: &str,
        me: Replica,
        upstream: usize,
        lanes: Vec<(usize, S)>,
    ) -> Result<Merger<S>, TransportError> {
        let expected: Vec<usize> = self::lanes(upstream, me.count)
            .into_iter()
            .filter(|(_, r)| *r == me.index)
            .map(|(k, _)| k)
            .collect();
        let by_source = by_replica(edge, me, "from", upstream, &expected, lanes)?;
        Ok(Merger {
            edge: edge.to_owned(),
            me,
            upstream,
            lanes: by_source,
            received: 0,
            ended: false,
        })
    }
}

impl<S: Subscriber> Subscriber for Merger<S> {
    fn edge(&self) -> &str {
        &self.edge
    }

    fn connect(&mut self) -> Result<(), TransportError> {
        for s in self.lanes.iter_mut().flatten() {
            s.connect()?;
        }
        Ok(())
    }

    fn recv(&mut self) -> Result<Option<ReceivedMessage>, TransportError> {
        if self.ended {
            // After end-of-stream: every lane's publisher finishes and leaves.
            for s in self.lanes.iter_mut().flatten() {
                if let Some(m) = s.recv()? {
                    drop(m);
                    return Err(lane_error(
                        &self.edge,
                        "a message arrived after end-of-stream".to_owned(),
                    ));
                }
            }
            return Ok(None);
        }
        let k = merge_source(self.me.index, self.upstream, self.me.count, self.received);
        let edge = &self.edge;
        let lane = self.lanes[k]
            .as_mut()
            .ok_or_else(|| lane_error(edge, format!("no lane from replica {k}")))?;
        let Some(message) = lane.recv()? else {
            return Ok(None);
        };
        self.received += 1;
        if is_end_of_stream(&message) {
            // The other lanes have nothing left but their own end-of-stream (see the module
            // docs): take and release each, and hand on one.
            for (j, s) in self.lanes.iter_mut().enumerate() {
                let Some(s) = s.as_mut().filter(|_| j != k) else {
                    continue;
                };
                match s.recv()? {
                    Some(m) if is_end_of_stream(&m) => {}
                    Some(_) => {
                        return Err(lane_error(
                            edge,
                            format!(
                                "replica {j} sent a frame after replica {k} ended the stream; the upstream replicas are out of step"
                            ),
                        ));
                    }
                    None => return Ok(None),
                }
            }
            self.ended = true;
        }
        Ok(Some(message))
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::message::{MessageView, MessageWriter};
    use crate::stage::run_stage;
    use crate::testkit::{Forward, SyntheticSource, VerifySink};
    use crate::transport::EdgeConfig;
    use crate::{Plan, Stage, StageError};

    #[test]
    fn lanes_pair_replicas_that_exchange_messages_only() {
        assert_eq!(lanes(1, 1), vec![(0, 0)]);
        assert_eq!(lanes(2, 2), vec![(0, 0), (1, 1)]);
        assert_eq!(lanes(1, 3), vec![(0, 0), (0, 1), (0, 2)]);
        assert_eq!(lanes(2, 4), vec![(0, 0), (0, 2), (1, 1), (1, 3)]);
        assert_eq!(lanes(2, 3).len(), 6);
        // Every message goes over a lane, and both ends agree on it.
        for (a, b) in [
            (1, 1),
            (2, 2),
            (1, 3),
            (3, 1),
            (2, 3),
            (3, 2),
            (2, 4),
            (4, 6),
        ] {
            let all = lanes(a, b);
            let mut sent_by = vec![0u64; a];
            let mut taken_by = vec![0u64; b];
            for i in 0..60u64 {
                let (k, r) = ((i % a as u64) as usize, (i % b as u64) as usize);
                assert_eq!(deal_target(k, a, b, sent_by[k]), r, "{a}->{b} message {i}");
                assert_eq!(
                    merge_source(r, a, b, taken_by[r]),
                    k,
                    "{a}->{b} message {i}"
                );
                assert!(all.contains(&(k, r)));
                sent_by[k] += 1;
                taken_by[r] += 1;
            }
        }
        assert_eq!(lane_name("lift-refine", 1, 1, (0, 0)), "lift-refine");
        assert_eq!(lane_name("lift-refine", 1, 2, (0, 1)), "lift-refine.0-1");
    }

    /// [`Forward`], but slow on every third frame, so replicas finish out of order.
    struct Uneven(Forward);

    impl Stage for Uneven {
        fn name(&self) -> &str {
            "uneven"
        }
        fn plan(&mut self, input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
            if input.is_some_and(|v| v.frame() % 3 == 0) {
                std::thread::sleep(Duration::from_millis(3));
            }
            self.0.plan(input)
        }
        fn write(
            &mut self,
            input: Option<&MessageView<'_>>,
            out: &mut MessageWriter<'_>,
        ) -> Result<(), StageError> {
            self.0.write(input, out)
        }
    }

    type Ends = (
        Vec<Vec<(usize, crate::transport::inproc::InprocPublisher)>>,
        Vec<Vec<(usize, crate::transport::inproc::InprocSubscriber)>>,
    );

    /// source -> `a` replicas -> `b` replicas -> sink, every frame checked in order.
    fn stream(a: usize, b: usize, frames: u64, failed: &[u64]) {
        let config = EdgeConfig::new(2, 1 << 16);
        let counts = [1, a, b, 1];
        let mut edges: Vec<Ends> = (0..3)
            .map(|e| inproc_lanes(&format!("e{e}"), counts[e], counts[e + 1], &config).unwrap())
            .collect();
        let report = std::thread::scope(|scope| {
            let mut handles = Vec::new();
            for level in 0..4 {
                for index in 0..counts[level] {
                    let me = Replica {
                        index,
                        count: counts[level],
                    };
                    let input_lanes =
                        (level > 0).then(|| std::mem::take(&mut edges[level - 1].1[index]));
                    let output_lanes =
                        (level < 3).then(|| std::mem::take(&mut edges[level].0[index]));
                    let failed = failed.to_vec();
                    handles.push(scope.spawn(move || {
                        let input = input_lanes.map(|lanes| {
                            Box::new(Merger::new("in", me, counts[level - 1], lanes).unwrap())
                                as Box<dyn Subscriber>
                        });
                        let output = output_lanes.map(|lanes| {
                            Box::new(Dealer::new("out", me, counts[level + 1], lanes).unwrap())
                                as Box<dyn Publisher>
                        });
                        let mut sink = VerifySink::new();
                        sink.expect_failed = failed.clone();
                        let mut source = SyntheticSource::new(frames, 1000);
                        source.fail_frames = failed;
                        let mut middle = Uneven(Forward);
                        let stage: &mut dyn Stage = match level {
                            0 => &mut source,
                            3 => &mut sink,
                            _ => &mut middle,
                        };
                        let profile = run_stage(stage, input, output).unwrap();
                        (level, profile, sink.report)
                    }));
                }
            }
            let mut report = None;
            for h in handles {
                let (level, profile, r) = h.join().unwrap();
                if level == 3 {
                    assert_eq!(profile.frames_failed_upstream, failed.len() as u64);
                    report = Some(r);
                }
            }
            report.unwrap()
        });
        assert_eq!(
            report.errors,
            Vec::<String>::new(),
            "{a} -> {b}, {frames} frames"
        );
        assert_eq!(report.frames_ok, frames - failed.len() as u64, "{a} -> {b}");
    }

    #[test]
    fn replicated_stages_deliver_every_frame_once_in_order() {
        for (a, b) in [(1, 1), (2, 2), (1, 3), (3, 1), (2, 3), (3, 2), (2, 4)] {
            stream(a, b, 11, &[4]);
        }
    }

    #[test]
    fn replicas_without_frames_still_end_the_stream() {
        stream(3, 2, 0, &[]);
        stream(3, 4, 2, &[]);
        stream(4, 1, 1, &[0]);
    }

    #[test]
    fn a_dealer_refuses_lanes_that_do_not_fit_the_replicas() {
        let config = EdgeConfig::new(2, 4096);
        let (mut publishers, _subscribers) = inproc_lanes("e", 2, 2, &config).unwrap();
        let wrong = std::mem::take(&mut publishers[1]);
        let me = Replica { index: 0, count: 2 };
        let e = Dealer::new("e", me, 2, wrong).err().unwrap();
        assert!(e.to_string().contains("needs lanes to [0]"), "{e}");
    }
}
