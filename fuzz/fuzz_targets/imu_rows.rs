//! IMU recordings' CSV rows on arbitrary text: never a panic, and every row that parses has the
//! asked-for number of finite values.
#![no_main]

use ati_imu::recording::numeric_rows;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let cols = text.len() % 11;
    if let Ok(rows) = numeric_rows("fuzz.csv", text, "Time", cols) {
        for (_, v) in rows {
            assert!(v.len() >= cols && v.iter().take(cols).all(|x| x.is_finite()));
        }
    }
});
