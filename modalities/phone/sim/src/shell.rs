//! The emulated phone's services: `shell`, `shell,v2` (a handful of commands — not a shell:
//! nothing is run on this machine), `sync:` into the sandbox, and `localabstract:NAME`.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;

use crate::agent::{self, Listener, MAIN_CLASS};
use crate::phone::{DEVICE_TMP, Phone};
use crate::wire::StreamIo;

type Task = Pin<Box<dyn Future<Output = ()> + Send>>;

/// The task serving `service` on `io`, or `None` if this phone has no such service.
pub fn service(service: &str, io: StreamIo, phone: Arc<Phone>) -> Option<Task> {
    if let Some(rest) = service.strip_prefix("shell") {
        let (opts, cmd) = rest.split_once(':')?;
        let v2 = opts.split(',').any(|o| o == "v2");
        let cmd = cmd.to_string();
        return Some(Box::pin(shell(cmd, v2, io, phone)));
    }
    if service == "sync:" {
        return Some(Box::pin(sync(io, phone)));
    }
    if let Some(name) = service.strip_prefix("localabstract:") {
        // As adbd does: a socket nobody listens on refuses the OPEN (the host's client gets FAIL).
        let sock = connect_abstract(name).ok()?;
        return Some(Box::pin(localabstract(sock, io)));
    }
    None
}

/// Output of a shell command, in v1 (raw bytes) or v2 (packets) framing.
struct Out<'a> {
    io: &'a StreamIo,
    v2: bool,
}

impl Out<'_> {
    async fn packet(&self, id: u8, data: &[u8]) -> std::io::Result<()> {
        if !self.v2 {
            return if id == 3 { Ok(()) } else { self.io.write(data).await };
        }
        let mut p = Vec::with_capacity(5 + data.len());
        p.push(id);
        p.extend_from_slice(&(data.len() as u32).to_le_bytes());
        p.extend_from_slice(data);
        self.io.write(&p).await
    }
    async fn stdout(&self, s: &str) -> std::io::Result<()> {
        self.packet(1, s.as_bytes()).await
    }
    async fn stderr(&self, s: &str) -> std::io::Result<()> {
        self.packet(2, s.as_bytes()).await
    }
    async fn exit(&self, code: u8) -> std::io::Result<()> {
        self.packet(3, &[code]).await
    }
}

/// Splits a command line into words (single and double quotes group; no expansion).
fn words(line: &str) -> Vec<String> {
    let (mut out, mut cur, mut quote, mut any) = (Vec::new(), String::new(), None, false);
    for c in line.chars() {
        match (quote, c) {
            (None, '\'' | '"') => {
                quote = Some(c);
                any = true;
            }
            (Some(q), c) if c == q => quote = None,
            (None, c) if c.is_whitespace() => {
                if any {
                    out.push(std::mem::take(&mut cur));
                    any = false;
                }
            }
            (_, c) => {
                cur.push(c);
                any = true;
            }
        }
    }
    if any {
        out.push(cur);
    }
    out
}

async fn shell(cmd: String, v2: bool, mut io: StreamIo, phone: Arc<Phone>) {
    let code = {
        let out = Out { io: &io, v2 };
        run(&cmd, &out, &phone).await
    };
    let code = match code {
        Ok(Run::Done(c)) => c,
        Ok(Run::Agent(mut a)) => {
            // The agent lives as long as its shell stream: the host closing it is the hang-up.
            let mut rx = a.1;
            loop {
                tokio::select! {
                    line = rx.recv() => match line {
                        Some(l) => {
                            let out = Out { io: &io, v2 };
                            if out.stdout(&format!("{l}\n")).await.is_err() { break; }
                        }
                        None => break,
                    },
                    more = io.read() => if more.is_none() { break },
                }
            }
            a.0.stop();
            // As sh reports a process killed by SIGKILL.
            if a.0.was_killed() { 137 } else { 0 }
        }
        Err(_) => return,
    };
    let out = Out { io: &io, v2 };
    let _ = out.exit(code).await;
    io.close();
}

enum Run {
    Done(u8),
    Agent((Agent, tokio::sync::mpsc::UnboundedReceiver<String>)),
}
use crate::agent::Agent;

async fn run(line: &str, out: &Out<'_>, phone: &Phone) -> std::io::Result<Run> {
    let mut w = words(line);
    let mut env = Vec::new();
    while w.first().is_some_and(|x| x.contains('=') && !x.starts_with('=')) {
        let kv = w.remove(0);
        if let Some((k, v)) = kv.split_once('=') {
            env.push((k.to_string(), v.to_string()));
        }
    }
    let Some(prog) = w.first().cloned() else { return Ok(Run::Done(0)) };
    let args = &w[1..];
    Ok(Run::Done(match prog.as_str() {
        "echo" => {
            out.stdout(&format!("{}\n", args.join(" "))).await?;
            0
        }
        "true" => 0,
        "exit" => args.first().and_then(|a| a.parse().ok()).unwrap_or(0),
        "id" => {
            out.stdout("uid=2000(shell) gid=2000(shell) groups=2000(shell),3003(inet) context=u:r:shell:s0\n").await?;
            0
        }
        "getprop" => {
            let v = match args.first().map(String::as_str) {
                Some("ro.product.model") => phone.model.clone(),
                Some("ro.build.version.release") => "15".into(),
                Some("ro.build.version.sdk") => "35".into(),
                Some("ro.product.manufacturer") => "samsung".into(),
                _ => String::new(),
            };
            out.stdout(&format!("{v}\n")).await?;
            0
        }
        "ls" => {
            let target = args.iter().find(|a| !a.starts_with('-')).cloned().unwrap_or_else(|| DEVICE_TMP.into());
            match phone.map(&target) {
                Some(p) if p.is_dir() => {
                    let mut names: Vec<String> = std::fs::read_dir(&p)?
                        .filter_map(|e| e.ok())
                        .map(|e| e.file_name().to_string_lossy().into_owned())
                        .collect();
                    names.sort();
                    out.stdout(&names.iter().map(|n| format!("{n}\n")).collect::<String>()).await?;
                    0
                }
                Some(p) if p.exists() => {
                    out.stdout(&format!("{target}\n")).await?;
                    0
                }
                _ => {
                    out.stderr(&format!("ls: {target}: No such file or directory\n")).await?;
                    1
                }
            }
        }
        "rm" => {
            let mut code = 0;
            for a in args.iter().filter(|a| !a.starts_with('-')) {
                match phone.map(a) {
                    Some(p) if p.is_file() => std::fs::remove_file(p)?,
                    _ if args.iter().any(|x| x == "-f") => {}
                    _ => {
                        out.stderr(&format!("rm: {a}: No such file or directory\n")).await?;
                        code = 1;
                    }
                }
            }
            code
        }
        "app_process" => return app_process(&env, args, out, phone).await,
        other => {
            out.stderr(&format!("/system/bin/sh: {other}: inaccessible or not found\n")).await?;
            127
        }
    }))
}

/// `CLASSPATH=JAR app_process / CLASS [--socket NAME]`: starts the simulated agent if JAR was
/// pushed (a zip) and CLASS is the agent's.
async fn app_process(env: &[(String, String)], args: &[String], out: &Out<'_>, phone: &Phone) -> std::io::Result<Run> {
    let classpath = env.iter().find(|(k, _)| k == "CLASSPATH").map(|(_, v)| v.clone()).unwrap_or_default();
    let class = args.iter().skip_while(|a| a.as_str() != "/").nth(1).cloned().unwrap_or_default();
    let not_found = |why: &str| {
        format!(
            "java.lang.ClassNotFoundException: Didn't find class \"{class}\" on path: DexPathList[[zip file \
                \"{classpath}\"]] ({why})\n"
        )
    };
    let jar = phone.map(&classpath).and_then(|p| std::fs::read(p).ok());
    let Some(jar) = jar.filter(|b| b.starts_with(b"PK\x03\x04")) else {
        out.stderr(&not_found("no such jar")).await?;
        return Ok(Run::Done(1));
    };
    // A phone runs classes.dex; the simulator also takes the JVM classes phone/build.sh makes
    // where no d8 exists. Entry names are stored in the clear in a zip's headers.
    let entry = format!("{}.class", MAIN_CLASS.replace('.', "/"));
    let has = |needle: &[u8]| jar.windows(needle.len()).any(|w| w == needle);
    if class != MAIN_CLASS || !(has(b"classes.dex") || has(entry.as_bytes())) {
        out.stderr(&not_found("not in the jar")).await?;
        return Ok(Run::Done(1));
    }
    let socket =
        args.iter().skip_while(|a| a.as_str() != "--socket").nth(1).cloned().unwrap_or_else(|| "ati-camera".into());
    let listener = match Listener::bind(&format!("@{socket}")) {
        Ok(l) => l,
        Err(e) => {
            out.stderr(&format!("ati-agent: {e}\n")).await?;
            return Ok(Run::Done(1));
        }
    };
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    let a = agent::spawn(phone.world.clone(), listener, move |l| {
        let _ = tx.send(l);
    });
    Ok(Run::Agent((a, rx)))
}

/// `sync:`: STAT, SEND/DATA/DONE into the sandbox, QUIT. Anything else fails the request.
async fn sync(mut io: StreamIo, phone: Arc<Phone>) {
    let reply = |id: &[u8; 4], words: &[u32], msg: &[u8]| {
        let mut b = id.to_vec();
        for w in words {
            b.extend_from_slice(&w.to_le_bytes());
        }
        b.extend_from_slice(msg);
        b
    };
    let fail = |m: &str| reply(b"FAIL", &[m.len() as u32], m.as_bytes());
    loop {
        let Some(h) = io.read_exact(8).await else { return };
        let len = u32::from_le_bytes([h[4], h[5], h[6], h[7]]) as usize;
        let id: [u8; 4] = [h[0], h[1], h[2], h[3]];
        match &id {
            b"QUIT" => break,
            b"STAT" | b"SEND" if len > 1024 => {
                let _ = io.write(&fail("path too long")).await;
                break;
            }
            b"STAT" => {
                let Some(p) = io.read_exact(len).await else { return };
                let path = String::from_utf8_lossy(&p).into_owned();
                let meta = phone.map(&path).and_then(|f| std::fs::metadata(f).ok());
                let words = match (&meta, path.trim_end_matches('/') == DEVICE_TMP) {
                    (_, true) => [0o040_771, 4096, 0],
                    (Some(m), _) => {
                        let mtime = m
                            .modified()
                            .ok()
                            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                            .map_or(0, |d| d.as_secs() as u32);
                        [if m.is_dir() { 0o040_755 } else { 0o100_644 }, m.len() as u32, mtime]
                    }
                    (None, _) => [0, 0, 0],
                };
                if io.write(&reply(b"STAT", &words, &[])).await.is_err() {
                    return;
                }
            }
            b"SEND" => {
                let Some(p) = io.read_exact(len).await else { return };
                let spec = String::from_utf8_lossy(&p).into_owned();
                let path = spec.rsplit_once(',').map_or(spec.as_str(), |(p, _)| p).to_string();
                let mut data = Vec::new();
                let outcome = loop {
                    let Some(h) = io.read_exact(8).await else { return };
                    let n = u32::from_le_bytes([h[4], h[5], h[6], h[7]]) as usize;
                    match &h[..4] {
                        b"DATA" if n <= 64 * 1024 => {
                            let Some(chunk) = io.read_exact(n).await else { return };
                            data.extend(chunk);
                        }
                        b"DATA" => break Err(format!("DATA chunk of {n} bytes is over 64 KiB")),
                        b"DONE" => break Ok(()),
                        other => break Err(format!("unexpected {:?} in SEND", String::from_utf8_lossy(other))),
                    }
                };
                let written = outcome.and_then(|()| {
                    let target =
                        phone.map(&path).ok_or_else(|| format!("couldn't create file: {path}: Permission denied"))?;
                    std::fs::write(&target, &data).map_err(|e| format!("couldn't create file: {path}: {e}"))
                });
                let r = match written {
                    Ok(()) => reply(b"OKAY", &[0], &[]),
                    Err(m) => fail(&m),
                };
                if io.write(&r).await.is_err() {
                    return;
                }
            }
            other => {
                let _ =
                    io.write(&fail(&format!("unsupported sync request {:?}", String::from_utf8_lossy(other)))).await;
                break;
            }
        }
    }
    io.close();
}

fn connect_abstract(name: &str) -> std::io::Result<tokio::net::UnixStream> {
    use std::os::linux::net::SocketAddrExt;
    let a = std::os::unix::net::SocketAddr::from_abstract_name(name)?;
    let s = std::os::unix::net::UnixStream::connect_addr(&a)?;
    s.set_nonblocking(true)?;
    tokio::net::UnixStream::from_std(s)
}

/// `localabstract:NAME`: a byte pipe to the abstract unix socket NAME on this machine.
async fn localabstract(sock: tokio::net::UnixStream, mut io: StreamIo) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let (mut r, mut w) = sock.into_split();
    let mut buf = vec![0u8; 64 * 1024];
    loop {
        tokio::select! {
            n = r.read(&mut buf) => match n {
                Ok(0) | Err(_) => break,
                Ok(n) => if io.write(&buf[..n]).await.is_err() { break },
            },
            more = io.read() => match more {
                Some(d) => if w.write_all(&d).await.is_err() { break },
                None => break,
            },
        }
    }
    io.close();
}
