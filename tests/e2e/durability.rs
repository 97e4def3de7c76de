//! kill -9 durability: `atid serve` on a real SQLite file, table edits over REST from a client,
//! SIGKILL at seeded random moments, restart, and check that every edit the daemon acknowledged
//! is in the table it serves after the restart (an edit in flight at the kill may or may not be).
//! The contract: an edit is committed to the store (WAL) before its reply, so a crash of the
//! process loses no acknowledged edit.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use ati_e2e::Daemon;

const TOKEN: &str = "durability";
const KILLS: usize = 50;

/// One request with this test's token.
fn request(addr: &str, method: &str, path: &str, body: &str) -> Option<(u16, String)> {
    ati_e2e::request(addr, method, path, body, TOKEN)
}

/// The served table: per context, the consolidated arm (None: not in the table).
fn table(addr: &str) -> Vec<Option<u64>> {
    let (status, body) =
        request(addr, "GET", "/api/v1/modalities/camera/table", "").expect("the daemon answers after a restart");
    assert_eq!(status, 200, "{body}");
    let v: serde_json::Value = serde_json::from_str(&body).expect("JSON");
    v["cells"]
        .as_array()
        .expect("cells")
        .iter()
        .map(|c| if c["consolidated"].as_bool() == Some(true) { c["arm"].as_u64() } else { None })
        .collect()
}

/// A small seeded generator (the test must replay the same kills).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self, n: u64) -> u64 {
        self.0 = self.0.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 33) % n
    }
}

#[derive(Default)]
struct Edits {
    /// Per context, the last arm the daemon acknowledged.
    acked: Vec<Option<u64>>,
    /// The edit sent and not yet answered.
    in_flight: Option<(usize, u64)>,
    count: usize,
}

#[test]
fn acknowledged_table_edits_survive_fifty_kill_9s() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("atid.toml");
    std::fs::write(
        &cfg,
        format!(
            "[store]\npath = \"{}\"\n\n[[modality]]\nname = \"camera\"\ndevice = \"embedded:sim-camera\"\nmode = \
                \"learn\"\nsource = {{ kind = \"scripted\" }}\n\n[escalation]\nl4 = \"\"\n",
            dir.path().join("atid.db").display()
        ),
    )
    .unwrap();
    let mut rng = Lcg(20_261_217);
    let edits = Arc::new(Mutex::new(Edits { acked: vec![None; 25], ..Edits::default() }));
    let mut lost_in_flight = 0;
    for kill in 0..=KILLS {
        let mut d = Daemon::start(dir.path(), TOKEN, &["--config", cfg.to_str().unwrap()]);
        // After a restart: the store opened, the table has its shape, and every acknowledged edit is there.
        let served = table(&d.http);
        assert_eq!(served.len(), 25, "the table's shape after kill {kill}");
        {
            let mut e = edits.lock().unwrap();
            for (c, want) in e.acked.clone().iter().enumerate() {
                let got = served[c];
                let in_flight = e.in_flight.filter(|(ic, _)| *ic == c).map(|(_, a)| a);
                assert!(
                    got == *want || (in_flight.is_some() && got == in_flight),
                    "kill {kill}: context {c} holds {got:?}, acknowledged {want:?}"
                );
                if let Some(a) = in_flight
                    && got == Some(a)
                {
                    e.acked[c] = Some(a); // the unanswered edit had been committed: it is the state now
                } else if in_flight.is_some() {
                    lost_in_flight += 1;
                }
            }
            e.in_flight = None;
        }
        if kill == KILLS {
            assert!(d.stop(), "a clean stop at the end");
            break;
        }
        let stop = Arc::new(AtomicBool::new(false));
        let (http, e2, s2, seed) = (d.http.clone(), edits.clone(), stop.clone(), rng.next(u64::MAX));
        let client = std::thread::spawn(move || {
            let mut r = Lcg(seed);
            while !s2.load(Ordering::Relaxed) {
                let (c, a) = (r.next(25) as usize, r.next(9));
                e2.lock().unwrap().in_flight = Some((c, a));
                match request(
                    &http,
                    "PUT",
                    &format!("/api/v1/modalities/camera/table/cells/{c}"),
                    &format!("{{\"arm\": {a}}}"),
                ) {
                    Some((200, _)) => {
                        let mut e = e2.lock().unwrap();
                        e.acked[c] = Some(a);
                        e.in_flight = None;
                        e.count += 1;
                    }
                    Some((status, body)) => panic!("edit refused: {status} {body}"),
                    None => return, // killed mid-request
                }
            }
        });
        std::thread::sleep(Duration::from_millis(30 + rng.next(400)));
        d.child.kill().unwrap(); // SIGKILL
        d.child.wait().unwrap();
        stop.store(true, Ordering::Relaxed);
        client.join().unwrap();
    }
    let e = edits.lock().unwrap();
    assert!(e.count > KILLS * 3, "enough acknowledged edits to mean something: {}", e.count);
    println!(
        "{KILLS} kills, {} acknowledged edits, none lost; {lost_in_flight} unanswered edits were not applied",
        e.count
    );
}
