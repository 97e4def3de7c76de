//! An L4 in this process: a hosted [`Model`] called with the same OIP messages a remote server
//! gets (so both paths parse answers alike), on one thread of its own at the lowest CPU priority.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ati_proto::inference as pb;

use crate::answer::{Answer, ClientStats, L4Error};
use crate::client::{image_request, parse_answer};
use crate::escalator::{Asked, ImageL4};
use crate::server::Model;

type Job = (pb::ModelInferRequest, tokio::sync::oneshot::Sender<Result<pb::ModelInferResponse, tonic::Status>>);

/// A model on its own low-priority thread (nice 19 on Linux), so that on a small machine the local
/// loops (L1–L3) always win the CPU over advisory L4 work. Jobs whose caller has given up (deadline
/// passed) are skipped, not run.
pub struct LocalL4 {
    model: Arc<dyn Model>,
    jobs: Option<std::sync::mpsc::Sender<Job>>,
    worker: Option<std::thread::JoinHandle<()>>,
    stats: Mutex<ClientStats>,
}

impl LocalL4 {
    pub fn new(model: Arc<dyn Model>) -> Result<Self, L4Error> {
        let (jobs, rx) = std::sync::mpsc::channel::<Job>();
        let m = model.clone();
        let worker = std::thread::Builder::new()
            .name("ati-l4-local".into())
            .spawn(move || {
                lower_priority();
                // What loading the model allocated and freed (graph optimisation) goes back too.
                release_freed_memory();
                for (req, reply) in rx {
                    if reply.is_closed() {
                        continue;
                    }
                    let _ = reply.send(m.infer(&req));
                    release_freed_memory();
                }
            })
            .map_err(|e| L4Error::Unavailable(format!("cannot start the local L4 thread: {e}")))?;
        Ok(Self { model, jobs: Some(jobs), worker: Some(worker), stats: Mutex::new(ClientStats::default()) })
    }

    async fn call(&self, req: pb::ModelInferRequest, deadline: Duration) -> Result<Answer, L4Error> {
        let started = Instant::now();
        let (tx, rx) = tokio::sync::oneshot::channel();
        let stopped = || L4Error::Unavailable("the local L4 thread has stopped".into());
        self.jobs.as_ref().ok_or_else(stopped)?.send((req, tx)).map_err(|_| stopped())?;
        let resp = match tokio::time::timeout(deadline, rx).await {
            Err(_) => return Err(L4Error::Deadline(deadline.as_millis() as u64)),
            Ok(Err(_)) => return Err(stopped()),
            Ok(Ok(Err(st))) => return Err(L4Error::Refused(st.message().to_string())),
            Ok(Ok(Ok(r))) => r,
        };
        Ok(Answer { latency: started.elapsed(), ..parse_answer(&resp)? })
    }
}

impl ImageL4 for LocalL4 {
    fn describe(&self) -> String {
        format!("local model {}", self.model.name())
    }

    fn classify_rgb(&self, width: usize, height: usize, rgb: Vec<u8>, deadline: Duration) -> Asked<'_> {
        Box::pin(async move {
            self.stats.lock().unwrap_or_else(|p| p.into_inner()).calls += 1;
            let r = self.call(image_request(self.model.name(), width, height, rgb), deadline).await;
            self.stats.lock().unwrap_or_else(|p| p.into_inner()).count(&r);
            r
        })
    }

    fn stats(&self) -> ClientStats {
        *self.stats.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// Closes the queue and waits for the inference in progress, so no model runs while the process
/// tears down its runtime (ONNX Runtime reported errors from a session still running at exit).
impl Drop for LocalL4 {
    fn drop(&mut self) {
        drop(self.jobs.take());
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

/// Hands the pages the call freed back to the OS (glibc keeps freed heap pages otherwise): the
/// model's activations are freed after each call (`Memory::Lean`), and an advisory model that ran a
/// minute ago should not stay resident. A few hundred µs after a call of ~150 ms.
fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: malloc_trim only walks and trims the allocator's own free lists; no preconditions.
        unsafe {
            libc::malloc_trim(0);
        }
    }
}

/// Nice 19 for the calling thread (Linux priorities are per thread); elsewhere a no-op.
fn lower_priority() {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: setpriority on the calling thread (who = 0) has no memory-safety preconditions.
        let r = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, 19) };
        if r != 0 {
            tracing::warn!(error = %std::io::Error::last_os_error(), "local L4 runs at normal priority");
        }
    }
}
