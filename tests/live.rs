//! `mm-record --live`: a client speaking the Foxglove WebSocket protocol (offering its names
//! as Lichtblick does, `foxglove.websocket.v1` and `foxglove.sdk.v1`) subscribes to `/tf` and `/arm/pid/output` and decodes what arrives; Ctrl-C ends the run and
//! the file it leaves replays. A stalled client and bogus subscriptions do not stop the run; an
//! address that cannot be served is refused before anything is written.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use prost::Message as _;
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket};

fn scratch(test: &str) -> PathBuf {
    common::scratch("live", test)
}

type Stdout = BufReader<std::process::ChildStdout>;

/// Spawns a command that serves live on a free loopback port; returns the child, the URL it
/// printed first, and its stdout (the lines after the URL).
fn spawn_live(command: &mut Command) -> (Child, String, Stdout) {
    let mut child = command
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("ws://"))
        .unwrap_or_else(|| panic!("no URL in {line:?}"))
        .to_string();
    assert!(url.starts_with("ws://127.0.0.1:"), "{url}");
    (child, url, stdout)
}

/// mm-record serving live at `speed`.
fn start(out: &Path, speed: &str, extra: &[&str]) -> (Child, String, Stdout) {
    spawn_live(
        Command::new(env!("CARGO_BIN_EXE_mm-record"))
            .args(["--live", ":0", "--speed", speed, "--force", "--out"])
            .arg(out)
            .args(extra),
    )
}

fn connect(url: &str) -> WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>> {
    let mut request = url.into_client_request().unwrap();
    // What Lichtblick's FoxgloveWebSocketPlayer offers: the protocol's first name and the
    // name the `foxglove` crate's server answers to (the same wire format).
    request.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.websocket.v1, foxglove.sdk.v1".parse().unwrap(),
    );
    let (ws, response) = tungstenite::connect(request).unwrap();
    assert_eq!(response.headers()["Sec-WebSocket-Protocol"], "foxglove.sdk.v1");
    ws
}

/// Reads until the server has advertised `topics`; returns topic → channel id.
fn advertised(
    ws: &mut WebSocket<impl std::io::Read + std::io::Write>,
    topics: &[&str],
) -> BTreeMap<String, u64> {
    let mut channels = BTreeMap::new();
    while !topics.iter().all(|t| channels.contains_key(*t)) {
        if let Message::Text(text) = ws.read().unwrap() {
            let v: serde_json::Value = serde_json::from_str(&text).unwrap();
            if v["op"] == "advertise" {
                for c in v["channels"].as_array().unwrap() {
                    assert_eq!(c["encoding"], "protobuf");
                    assert_eq!(c["schemaEncoding"], "protobuf");
                    channels.insert(
                        c["topic"].as_str().unwrap().to_string(),
                        c["id"].as_u64().unwrap(),
                    );
                }
            }
        }
    }
    channels
}

fn subscribe(ws: &mut WebSocket<impl std::io::Read + std::io::Write>, subscriptions: &[(u64, u64)]) {
    let list: Vec<serde_json::Value> = subscriptions
        .iter()
        .map(|(id, channel)| serde_json::json!({"id": id, "channelId": channel}))
        .collect();
    let text = serde_json::json!({"op": "subscribe", "subscriptions": list}).to_string();
    ws.send(Message::Text(text.into())).unwrap();
}

fn interrupt(child: &Child) {
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

fn finish(mut child: Child, mut stdout: Stdout) -> String {
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stdout, &mut rest).unwrap();
    let status = child.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(status.success(), "{status}: {rest}\n{err}");
    rest
}

fn replays(path: &Path) {
    let out = Command::new(env!("CARGO_BIN_EXE_mm-replay"))
        .arg(path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_live_client_gets_every_subscribed_message_and_ctrl_c_leaves_a_file_that_replays() {
    let dir = scratch("client");
    let file = dir.join("live.mcap");
    let (child, url, stdout) = start(&file, "1", &["--wait"]);
    let mut ws = connect(&url);
    let channels = advertised(&mut ws, &["/tf", "/arm/pid/output"]);
    subscribe(&mut ws, &[(1, channels["/tf"]), (2, channels["/arm/pid/output"])]);

    // Binary frames: opcode 1, subscription id (u32 LE), log time (u64 LE), the message.
    let mut pid: Vec<(u64, Vec<u8>)> = Vec::new();
    let mut tf = 0usize;
    let started = Instant::now();
    let mut interrupted = false;
    loop {
        let message = match ws.read() {
            Ok(m) => m,
            Err(_) => break, // the server closes the connection when the run ends
        };
        let Message::Binary(frame) = message else { continue };
        assert_eq!(frame[0], 1, "message data opcode");
        let subscription = u32::from_le_bytes(frame[1..5].try_into().unwrap());
        let log_time = u64::from_le_bytes(frame[5..13].try_into().unwrap());
        let payload = &frame[13..];
        match subscription {
            1 => {
                let m = foxglove::messages::FrameTransforms::decode(payload).unwrap();
                assert!(m.transforms.iter().any(|t| t.child_frame_id == "tool"));
                tf += 1;
            }
            2 => {
                let m = mm::wire::PidOutput::decode(payload).unwrap();
                assert_eq!((m.steps, m.torque_nm.len()), (1, 3), "one step per message");
                assert_eq!(log_time, 1_704_067_200_000_000_000 + m.first_step * 1_000_000);
                pid.push((m.first_step, payload.to_vec()));
            }
            other => panic!("subscription {other}"),
        }
        // Half a second of the run at real time, then Ctrl-C.
        if !interrupted && pid.len() >= 500 {
            interrupt(&child);
            interrupted = true;
        }
        assert!(started.elapsed() < Duration::from_secs(60), "the run did not end");
    }
    let rest = finish(child, stdout);
    assert!(interrupted && rest.contains("interrupted"), "{rest}");
    assert!(rest.contains("live at 1x"), "{rest}");
    assert!(tf >= 10, "{tf} /tf messages");

    // Nothing dropped: from the first step received to the last, every step arrived, with
    // the bytes the file holds for it.
    let steps: Vec<u64> = pid.iter().map(|p| p.0).collect();
    assert!(steps.windows(2).all(|w| w[1] == w[0] + 1), "a gap in {steps:?}");
    let bytes = std::fs::read(&file).unwrap();
    let mut in_file = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/arm/pid/output" {
            let step = mm::wire::PidOutput::decode(&m.data[..]).unwrap().first_step;
            in_file.insert(step, m.data.to_vec());
        }
    }
    for (step, payload) in &pid {
        assert_eq!(in_file.get(step), Some(payload), "step {step}");
    }
    // The file ends where the run was interrupted, well before 20 s, and replays.
    assert!(
        in_file.len() < 20_000 && in_file.len() >= pid.len(),
        "{}",
        in_file.len()
    );
    replays(&file);
}

#[test]
fn a_stalled_client_and_bogus_subscriptions_do_not_stop_the_run() {
    let dir = scratch("stalled");
    let file = dir.join("stalled.mcap");
    // The chapter's first 1.2 s at real time: the clients are there throughout.
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenarios/chapter-short.toml");
    let (child, url, stdout) = start(&file, "1", &["--scenario", scenario.to_str().unwrap()]);
    // A client that subscribes to everything and never reads: the server drops its oldest
    // messages once its queue is full.
    let mut stalled = connect(&url);
    let channels = advertised(&mut stalled, &["/tf", "/arm/pid/output", "/plant/state"]);
    let all: Vec<(u64, u64)> = channels
        .values()
        .enumerate()
        .map(|(k, c)| (k as u64 + 1, *c))
        .collect();
    subscribe(&mut stalled, &all);
    // One that subscribes to channels that do not exist, and one that leaves at once.
    let mut bogus = connect(&url);
    advertised(&mut bogus, &["/tf"]);
    subscribe(&mut bogus, &[(1, 60_000), (2, 60_001)]);
    drop(connect(&url));
    let rest = finish(child, stdout);
    assert!(rest.contains("wrote") && !rest.contains("interrupted"), "{rest}");
    drop((stalled, bogus));
    replays(&file);
    // Paced and served, the file is the one an unpaced run without a server writes.
    let plain = dir.join("plain.mcap");
    let out = Command::new(env!("CARGO_BIN_EXE_mm-record"))
        .args(["--scenario", scenario.to_str().unwrap(), "--force", "--out"])
        .arg(&plain)
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(std::fs::read(&plain).unwrap() == std::fs::read(&file).unwrap());
    let messages = mcap::MessageStream::new(&std::fs::read(&file).unwrap())
        .unwrap()
        .count();
    // Every step of the 1.2 s run is in the file (6 messages per arm step, and more).
    assert!(messages > 6 * 1200, "{messages}");
}

#[test]
fn an_address_that_cannot_be_served_is_one_line_and_exit_2_before_anything_is_written() {
    let dir = scratch("bind");
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port().to_string();
    let file = dir.join("never.mcap");
    for address in [port.as_str(), "192.0.2.1:9"] {
        let out = Command::new(env!("CARGO_BIN_EXE_mm-record"))
            .args(["--live", address, "--out"])
            .arg(&file)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(err.contains("--live") && err.contains("cannot serve"), "{err}");
        assert!(!file.exists());
    }
    // And a speed that is not one is a usage error.
    let out = Command::new(env!("CARGO_BIN_EXE_mm-record"))
        .args(["--live", ":0", "--speed", "-1", "--out"])
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(!file.exists());
}

#[test]
fn mm_evolve_live_streams_the_generations_the_file_records() {
    let dir = scratch("evolve");
    std::fs::write(
        dir.join("ga.toml"),
        "[ga]\npopulation = 8\ngenerations = 150\n[[ga.fitness.trajectories]]\nkind = \"move\"\n\
         offset_rad = [0.1, 0.1, 0.1]\nmove_s = 0.2\nhold_s = 0.1\n",
    )
    .unwrap();
    let (child, url, stdout) = spawn_live(
        Command::new(env!("CARGO_BIN_EXE_mm-evolve"))
            .args([
                "ga", "--config", "ga.toml", "--out", "ga.fcl", "--record", "ga.mcap",
            ])
            .args(["--force", "--quiet", "--threads", "1", "--live", ":0", "--wait"])
            .current_dir(&dir),
    );
    let mut ws = connect(&url);
    let channels = advertised(&mut ws, &["/evolution/generation"]);
    subscribe(&mut ws, &[(7, channels["/evolution/generation"])]);
    let mut received = Vec::new();
    while let Ok(message) = ws.read() {
        if let Message::Binary(frame) = message {
            assert_eq!(u32::from_le_bytes(frame[1..5].try_into().unwrap()), 7);
            received.push(frame[13..].to_vec());
        }
    }
    finish(child, stdout);
    // With --wait the run started on the subscription: every generation arrived, as the file
    // holds it.
    let bytes = std::fs::read(dir.join("ga.mcap")).unwrap();
    let in_file: Vec<Vec<u8>> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap().data.to_vec())
        .collect();
    assert!(!received.is_empty(), "no generation arrived");
    assert_eq!(in_file.len(), 151, "generations 0..=150");
    assert_eq!(in_file, received);
    let last = mm::wire::EvolutionGeneration::decode(&received[received.len() - 1][..]).unwrap();
    assert_eq!(last.generation, 150);
}

mod common;
