//! Synthetic stages for testing and measuring the transport with the real stage loop:
//!
//! - [`SyntheticSource`]: `frames` frames, each one `payload` tensor (u8) filled with a
//!   pattern derived from the frame index;
//! - [`Forward`]: copies every input tensor into an identical output message;
//! - [`VerifySink`]: checks that frames arrive exactly once and in order, and that every
//!   byte of every payload equals the pattern regenerated independently from the frame index.
//!
//! The pattern repeats a 4093-byte block (a prime length, so no shift by a multiple of 64
//! reproduces it) of xorshift64* bytes seeded by the frame index. Filling and checking use
//! `copy_from_slice` / slice equality (memcpy / memcmp), so they run at memory speed even in
//! unoptimised test builds.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crate::message::{DType, FrameMeta, MessageLayout, MessageView, MessageWriter, TensorSpec};
use crate::stage::{OutputPlan, Plan, Stage, StageError};

/// Length of the repeating pattern block.
pub const PATTERN_BLOCK: usize = 4093;

/// The pattern block of frame `frame`.
pub fn pattern_block(frame: u64) -> Vec<u8> {
    let mut x = frame.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03;
    let mut out = Vec::with_capacity(PATTERN_BLOCK + 8);
    while out.len() < PATTERN_BLOCK {
        // xorshift64*
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        out.extend_from_slice(&x.wrapping_mul(0x2545_F491_4F6C_DD1D).to_le_bytes());
    }
    out.truncate(PATTERN_BLOCK);
    out
}

/// Fills `out` with the pattern of `frame`.
pub fn fill_pattern(frame: u64, out: &mut [u8]) {
    let block = pattern_block(frame);
    for chunk in out.chunks_mut(PATTERN_BLOCK) {
        chunk.copy_from_slice(&block[..chunk.len()]);
    }
}

/// Whether `bytes` hold exactly the pattern of `frame`.
pub fn check_pattern(frame: u64, bytes: &[u8]) -> bool {
    let block = pattern_block(frame);
    bytes
        .chunks(PATTERN_BLOCK)
        .all(|chunk| chunk == &block[..chunk.len()])
}

/// 64-bit FNV-1a, folded over several messages (byte-identity checks of small streams).
pub fn fnv1a64_update(mut h: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// FNV-1a 64 offset basis.
pub const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// Nanoseconds since the Unix epoch (comparable between processes of one host).
pub fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// A source of `frames` frames with a `payload_len`-byte payload each.
pub struct SyntheticSource {
    /// Frames to produce.
    pub frames: u64,
    /// Payload bytes per frame.
    pub payload_len: u64,
    /// Sequence index written into every frame.
    pub sequence: u64,
    /// Frames whose `plan` fails with a frame error (to exercise FRAME_FAILED).
    pub fail_frames: Vec<u64>,
    /// When each `plan` call started (ns since epoch), if recording.
    pub plan_times_ns: Option<Vec<u64>>,
    next: u64,
}

impl SyntheticSource {
    /// A source of `frames` frames of `payload_len` bytes, sequence 0.
    pub fn new(frames: u64, payload_len: u64) -> SyntheticSource {
        SyntheticSource {
            frames,
            payload_len,
            sequence: 0,
            fail_frames: Vec::new(),
            plan_times_ns: None,
            next: 0,
        }
    }

    /// The message layout of one frame.
    pub fn layout(payload_len: u64) -> Result<MessageLayout, StageError> {
        Ok(MessageLayout::new(&[TensorSpec::new(
            "payload",
            DType::U8,
            &[payload_len],
        )])?)
    }
}

impl Stage for SyntheticSource {
    fn name(&self) -> &str {
        "synthetic-source"
    }

    fn plan(&mut self, _input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        if let Some(times) = &mut self.plan_times_ns {
            times.push(now_ns());
        }
        if self.next >= self.frames {
            return Ok(Plan::EndOfStream);
        }
        let frame = self.next;
        self.next += 1;
        if self.fail_frames.contains(&frame) {
            return Err(StageError::Frame(format!(
                "synthetic failure of frame {frame}"
            )));
        }
        Ok(Plan::Send(OutputPlan {
            meta: FrameMeta::frame(self.sequence, frame),
            layout: Self::layout(self.payload_len)?,
        }))
    }

    fn write(
        &mut self,
        _input: Option<&MessageView<'_>>,
        out: &mut MessageWriter<'_>,
    ) -> Result<(), StageError> {
        let frame = self.next - 1;
        fill_pattern(frame, out.tensor_by_name_mut("payload")?);
        Ok(())
    }
}

/// Copies each input message's tensors into an identical output message.
#[derive(Default)]
pub struct Forward;

impl Stage for Forward {
    fn name(&self) -> &str {
        "forward"
    }

    fn plan(&mut self, input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        let input = input.ok_or_else(|| StageError::Fatal("forward needs an input edge".into()))?;
        let specs: Vec<TensorSpec> = input
            .tensors()
            .map(|t| TensorSpec::new(t.name(), t.dtype(), t.shape()))
            .collect();
        Ok(Plan::Send(OutputPlan {
            meta: FrameMeta::frame(input.sequence(), input.frame()),
            layout: MessageLayout::new(&specs)?,
        }))
    }

    fn write(
        &mut self,
        input: Option<&MessageView<'_>>,
        out: &mut MessageWriter<'_>,
    ) -> Result<(), StageError> {
        let input = input.ok_or_else(|| StageError::Fatal("forward needs an input edge".into()))?;
        for (dst, src) in out.tensors_mut().into_iter().zip(input.tensors()) {
            dst.copy_from_slice(src.bytes());
        }
        Ok(())
    }
}

/// What a [`VerifySink`] found.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct VerifyReport {
    /// Frames whose payload matched.
    pub frames_ok: u64,
    /// FRAME_FAILED messages are counted by the stage profile; frames seen in total here.
    pub frames_seen: u64,
    /// Problems (wrong order, duplicates, corrupted bytes), at most 20 kept.
    pub errors: Vec<String>,
    /// Number of problems.
    pub error_count: u64,
    /// For each frame: when the sink finished with it, just before it was released (ns
    /// since epoch), if recording.
    pub release_times_ns: Vec<u64>,
    /// FNV-1a 64 over every received message's bytes, if enabled.
    pub digest: Option<u64>,
}

/// Checks order, uniqueness and content of every frame.
pub struct VerifySink {
    /// Findings.
    pub report: VerifyReport,
    /// Time to spend on each frame (a slow consumer).
    pub hold: Duration,
    /// Record release times.
    pub record_times: bool,
    /// Stop forever after this many frames (to be killed).
    pub stall_after: Option<u64>,
    /// Frames expected to be skipped as failed upstream.
    pub expect_failed: Vec<u64>,
    next: u64,
}

impl VerifySink {
    /// A sink expecting frames 0, 1, 2, ... in order.
    pub fn new() -> VerifySink {
        VerifySink {
            report: VerifyReport::default(),
            hold: Duration::ZERO,
            record_times: false,
            stall_after: None,
            expect_failed: Vec::new(),
            next: 0,
        }
    }

    /// Also fold every message's bytes into a digest.
    pub fn with_digest(mut self) -> VerifySink {
        self.report.digest = Some(FNV_OFFSET);
        self
    }

    fn problem(&mut self, s: String) {
        self.report.error_count += 1;
        if self.report.errors.len() < 20 {
            self.report.errors.push(s);
        }
    }
}

impl Default for VerifySink {
    fn default() -> Self {
        VerifySink::new()
    }
}

impl Stage for VerifySink {
    fn name(&self) -> &str {
        "verify-sink"
    }

    fn plan(&mut self, input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        let input =
            input.ok_or_else(|| StageError::Fatal("verify-sink needs an input edge".into()))?;
        if let Some(after) = self.stall_after
            && self.report.frames_seen >= after
        {
            println!("STALLED");
            loop {
                std::thread::sleep(Duration::from_secs(3600));
            }
        }
        while self.expect_failed.contains(&self.next) {
            self.next += 1;
        }
        self.report.frames_seen += 1;
        let frame = input.frame();
        if frame != self.next {
            self.problem(format!("expected frame {}, got frame {frame}", self.next));
        }
        self.next = frame + 1;
        match input.tensor("payload") {
            Some(t) if check_pattern(frame, t.bytes()) => self.report.frames_ok += 1,
            Some(_) => self.problem(format!(
                "frame {frame}: payload bytes differ from the pattern"
            )),
            None => self.problem(format!("frame {frame}: no payload tensor")),
        }
        if let Some(d) = self.report.digest {
            self.report.digest = Some(fnv1a64_update(d, input.as_bytes()));
        }
        if !self.hold.is_zero() {
            std::thread::sleep(self.hold);
        }
        if self.record_times {
            self.report.release_times_ns.push(now_ns());
        }
        Ok(Plan::Done)
    }

    fn write(
        &mut self,
        _input: Option<&MessageView<'_>>,
        _out: &mut MessageWriter<'_>,
    ) -> Result<(), StageError> {
        Err(StageError::Fatal("verify-sink sends nothing".into()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pattern_differs_per_frame_and_detects_one_flipped_byte() {
        let mut a = vec![0u8; 3 * PATTERN_BLOCK + 17];
        fill_pattern(7, &mut a);
        assert!(check_pattern(7, &a));
        assert!(!check_pattern(8, &a));
        a[2 * PATTERN_BLOCK + 5] ^= 1;
        assert!(!check_pattern(7, &a));
        // Not periodic in 64: a 64-byte shift does not match.
        let mut b = vec![0u8; PATTERN_BLOCK + 64];
        fill_pattern(1, &mut b);
        assert_ne!(&b[..PATTERN_BLOCK - 64], &b[64..PATTERN_BLOCK]);
    }
}
