//! The two stage hooks the pipeline needs: a source names the frame a failed `plan` was for
//! (`Stage::failed_frame`), and a sink sees every FRAME_FAILED message
//! (`Stage::upstream_failed`), so skipped frames reach the report with their right ids.

use proood_runtime::message::{
    DType, FrameMeta, MessageLayout, MessageView, MessageWriter, TensorSpec,
};
use proood_runtime::transport::inproc;
use proood_runtime::{EdgeConfig, OutputPlan, Plan, Stage, StageError, run_stage};

/// Frames 0..4 of sequence 3; frame 2 fails.
struct Source {
    next: u64,
    at: Option<(u64, u64)>,
}

impl Stage for Source {
    fn name(&self) -> &str {
        "source"
    }
    fn plan(&mut self, _: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        if self.next == 4 {
            return Ok(Plan::EndOfStream);
        }
        let f = self.next;
        self.next += 1;
        self.at = Some((3, f));
        if f == 2 {
            return Err(StageError::Frame("unreadable".into()));
        }
        Ok(Plan::Send(OutputPlan {
            meta: FrameMeta::frame(3, f),
            layout: MessageLayout::new(&[TensorSpec::new("x", DType::U8, &[1])])?,
        }))
    }
    fn write(
        &mut self,
        _: Option<&MessageView<'_>>,
        out: &mut MessageWriter<'_>,
    ) -> Result<(), StageError> {
        out.tensor_mut(0)?[0] = 1;
        Ok(())
    }
    fn failed_frame(&self) -> Option<(u64, u64)> {
        self.at
    }
}

#[derive(Default)]
struct Sink {
    seen: Vec<u64>,
    failed: Vec<(u64, u64, String)>,
}

impl Stage for Sink {
    fn name(&self) -> &str {
        "sink"
    }
    fn plan(&mut self, input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        self.seen.extend(input.map(|v| v.frame()));
        Ok(Plan::Done)
    }
    fn write(
        &mut self,
        _: Option<&MessageView<'_>>,
        _: &mut MessageWriter<'_>,
    ) -> Result<(), StageError> {
        Err(StageError::Fatal("sink".into()))
    }
    fn upstream_failed(&mut self, sequence: u64, frame: u64, reason: &str) {
        self.failed.push((sequence, frame, reason.to_owned()));
    }
}

#[test]
fn a_failed_source_frame_reaches_the_sink_with_its_own_id() {
    let (p, s) = inproc::channel("e", &EdgeConfig::new(2, 4096)).unwrap();
    let producer = std::thread::spawn(move || {
        let mut src = Source { next: 0, at: None };
        run_stage(&mut src, None, Some(Box::new(p))).unwrap()
    });
    let mut sink = Sink::default();
    let profile = run_stage(&mut sink, Some(Box::new(s)), None).unwrap();
    let sent = producer.join().unwrap();
    assert_eq!(sink.seen, vec![0, 1, 3]);
    assert_eq!(sink.failed.len(), 1);
    let (seq, frame, reason) = &sink.failed[0];
    assert_eq!(
        (*seq, *frame),
        (3, 2),
        "the failed frame's own id, not the previous frame's"
    );
    assert!(
        reason.contains("stage 'source'") && reason.contains("unreadable"),
        "{reason}"
    );
    assert_eq!((sent.frames, sent.frames_failed), (3, 1));
    assert_eq!(profile.frames_failed_upstream, 1);
}
