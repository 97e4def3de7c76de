//! The one contract every L4 meets: an OIP v2 server ([`L4Client`](crate::client::L4Client)), a
//! vision-language model ([`VlmClient`](crate::vlm::VlmClient)) or a model in this process
//! ([`LocalL4`](crate::local::LocalL4)). [`escalate`](crate::escalate::escalate) and the daemon
//! see only this trait, so a new kind of L4 is one more implementation.

use std::future::Future;
use std::pin::Pin;
use std::time::Duration;

use ati_core::escalation::Payload;

use crate::answer::{Answer, ClientStats, L4Error};

/// A boxed answer future (the trait is used as `dyn Escalator`).
pub type Asked<'a> = Pin<Box<dyn Future<Output = Result<Answer, L4Error>> + Send + 'a>>;

pub trait Escalator: Send + Sync {
    /// For logs and health: e.g. `oip grpc://10.0.0.2:8001 model imagenet-l4`.
    fn describe(&self) -> String;
    /// Whether this L4 can answer about `payload`; the error says what it takes instead.
    fn accepts(&self, payload: &Payload) -> Result<(), String>;
    /// Asks about a (validated, accepted) `payload`, giving up after `deadline`.
    fn ask<'a>(&'a self, payload: &'a Payload, deadline: Duration) -> Asked<'a>;
    fn stats(&self) -> ClientStats;
}

/// An L4 that classifies RGB images (all of today's): [`Escalator`] comes with it, refusing any
/// other payload before anything is sent.
pub trait ImageL4: Send + Sync {
    fn describe(&self) -> String;
    fn classify_rgb(&self, width: usize, height: usize, rgb: Vec<u8>, deadline: Duration) -> Asked<'_>;
    fn stats(&self) -> ClientStats;
}

impl<T: ImageL4> Escalator for T {
    fn describe(&self) -> String {
        ImageL4::describe(self)
    }

    fn accepts(&self, payload: &Payload) -> Result<(), String> {
        rgb_image(payload).map(|_| ())
    }

    fn ask<'a>(&'a self, payload: &'a Payload, deadline: Duration) -> Asked<'a> {
        match rgb_image(payload) {
            Ok((w, h, rgb)) => self.classify_rgb(w, h, rgb.to_vec(), deadline),
            Err(e) => Box::pin(std::future::ready(Err(L4Error::Refused(e)))),
        }
    }

    fn stats(&self) -> ClientStats {
        ImageL4::stats(self)
    }
}

/// The image of an image-only L4: (width, height, RGB bytes), or what it takes instead.
pub fn rgb_image(payload: &Payload) -> Result<(usize, usize, &[u8]), String> {
    match payload {
        Payload::Image { width, height, channels: 3, data } => Ok((*width as usize, *height as usize, data)),
        other => Err(format!("this L4 takes 3-channel images, not {}", kind(other))),
    }
}

fn kind(p: &Payload) -> String {
    match p {
        Payload::Image { channels, .. } => format!("{channels}-channel images"),
        Payload::Tensor { .. } => "tensors".into(),
        Payload::Audio { .. } => "audio".into(),
    }
}
