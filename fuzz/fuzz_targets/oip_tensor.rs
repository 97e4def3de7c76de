//! OIP v2 responses (what an L4 server sends back) on arbitrary bytes: decoding the protobuf and
//! reading every output as f32, i64 and BYTES never panics and never allocates from a claimed
//! shape alone.
#![no_main]

use ati_l4::tensor;
use ati_proto::inference::ModelInferResponse;
use libfuzzer_sys::fuzz_target;
use prost::Message;

fuzz_target!(|data: &[u8]| {
    let Ok(r) = ModelInferResponse::decode(data) else { return };
    for o in &r.outputs {
        let _ = tensor::elements(&o.name, &o.shape);
        if let Ok(out) = tensor::output(&r, &o.name) {
            let _ = out.len();
            let _ = out.f32s();
            let _ = out.i64s();
            let _ = out.strings();
        }
    }
});
