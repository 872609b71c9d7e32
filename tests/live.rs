//! `mm-record --live`: Lichtblick's client (`@foxglove/ws-protocol`'s `FoxgloveClient`, offering
//! only `foxglove.websocket.v1`) and an SDK client (`foxglove.sdk.v1`) follow the same run and
//! get what the file holds; a client subscribes to `/tf` and `/arm/pid/output` and decodes what
//! arrives; Ctrl-C ends the run and the file it leaves replays. A stalled client and bogus subscriptions do not stop the run; an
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
    connect_offering(url, "foxglove.websocket.v1, foxglove.sdk.v1", "foxglove.sdk.v1")
}

/// A client offering `offer`; the server must answer `answer`.
fn connect_offering(
    url: &str,
    offer: &str,
    answer: &str,
) -> WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>> {
    let mut request = url.into_client_request().unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", offer.parse().unwrap());
    let (ws, response) = tungstenite::connect(request).unwrap();
    assert_eq!(
        response.headers()["Sec-WebSocket-Protocol"],
        answer,
        "offered {offer}"
    );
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

/// Every message of `topic` in the file: (log time, bytes), in the file's order.
fn in_file(bytes: &[u8], topic: &str) -> Vec<(u64, Vec<u8>)> {
    mcap::MessageStream::new(bytes)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.channel.topic == topic)
        .map(|m| (m.log_time, m.data.to_vec()))
        .collect()
}

/// The share of the file's messages of a topic, from the first one the client received to the
/// end of the run, that it received; and that what it received is the file's, in its order.
fn share_received(file: &[(u64, Vec<u8>)], received: &[(u64, Vec<u8>)], who: &str) -> f64 {
    assert!(!received.is_empty(), "{who}: nothing arrived");
    let from = file
        .iter()
        .position(|m| *m == received[0])
        .unwrap_or_else(|| panic!("{who}: its first message is not in the file"));
    // In order and from the file: each received message is found after the one before it.
    let mut at = from;
    for (k, m) in received.iter().enumerate() {
        at += file[at..]
            .iter()
            .position(|f| f == m)
            .unwrap_or_else(|| panic!("{who}: message {k} (log time {}) is not the file's next", m.0));
        at += 1;
    }
    received.len() as f64 / (file.len() - from) as f64
}

#[test]
fn lichtblicks_client_and_an_sdk_client_follow_a_real_time_run() {
    let Some(tsx) = common::viewer_tsx() else { return };
    let dir = scratch("lichtblick");
    let file = dir.join("live.mcap");
    // 4 s at real time: whichever client subscribes first starts the run (--wait), and the
    // other, a Node process starting up, is there well before its end.
    let scenario = dir.join("live.toml");
    std::fs::write(&scenario, "name = \"live\"\n[timing]\nduration_s = 4.0\n").unwrap();
    let wall = Instant::now();
    let (child, url, stdout) = start(&file, "1", &["--wait", "--scenario", scenario.to_str().unwrap()]);
    let topics = ["/tf", "/arm/pid/output", "/plant/state"];
    let seen = dir.join("lichtblick.json");
    let lichtblick = Command::new(&tsx)
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/viewer-check"))
        .arg("live.ts")
        .arg(&url)
        .arg(topics.join(","))
        .arg(&seen)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The SDK's own name, beside it on the same run.
    let sdk = std::thread::spawn({
        let url = url.clone();
        move || {
            let mut ws = connect_offering(&url, "foxglove.sdk.v1", "foxglove.sdk.v1");
            let channels = advertised(&mut ws, &["/arm/pid/output"]);
            subscribe(&mut ws, &[(1, channels["/arm/pid/output"])]);
            let mut received = Vec::new();
            // Until the server closes the connection at the end of the run.
            while let Ok(message) = ws.read() {
                if let Message::Binary(frame) = message {
                    let log_time = u64::from_le_bytes(frame[5..13].try_into().unwrap());
                    received.push((log_time, frame[13..].to_vec()));
                }
            }
            received
        }
    });
    let rest = finish(child, stdout);
    let run_wall = wall.elapsed();
    assert!(
        rest.contains("live at 1x") && !rest.contains("interrupted"),
        "{rest}"
    );
    let out = lichtblick.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "the ws-protocol client: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let sdk_received = sdk.join().unwrap();
    let bytes = std::fs::read(&file).unwrap();
    let saw: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&seen).unwrap()).unwrap();

    // The handshake and what the client was told.
    assert_eq!(saw["subprotocol"], "foxglove.websocket.v1");
    assert_eq!(saw["serverInfo"]["op"], "serverInfo");
    assert_eq!(
        saw["serverInfo"]["name"],
        format!("mm {}", env!("CARGO_PKG_VERSION"))
    );
    let advertised: std::collections::BTreeSet<String> = saw["advertised"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["topic"].as_str().unwrap().to_string())
        .collect();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let channels: std::collections::BTreeSet<String> =
        summary.channels.values().map(|c| c.topic.clone()).collect();
    assert_eq!(
        advertised, channels,
        "the advertised topics are the file's channels"
    );

    let epoch = 1_704_067_200_000_000_000u64;
    for topic in topics {
        let t = &saw["topics"][topic];
        let messages = t["messages"].as_array().unwrap_or_else(|| panic!("{topic}: {t}"));
        let received: Vec<(u64, Vec<u8>)> = messages
            .iter()
            .map(|m| {
                let log_time: u64 = m["logTime"].as_str().unwrap().parse().unwrap();
                let data = base64_decode(m["data"].as_str().unwrap());
                (log_time, data)
            })
            .collect();
        let file = in_file(&bytes, topic);
        let share = share_received(&file, &received, &format!("ws-protocol {topic}"));
        eprintln!(
            "ws-protocol client {topic}: {} messages, {:.1} % of the file's since its first",
            received.len(),
            100.0 * share
        );
        assert!(share >= 0.95, "{topic}: {:.1} %", 100.0 * share);
        // Log times advance with the run, on the recording's clock, to its last message.
        assert!(
            received.windows(2).all(|w| w[0].0 <= w[1].0),
            "{topic}: log times go back"
        );
        assert!(received[0].0 >= epoch, "{topic}");
        assert_eq!(
            received.last(),
            file.last(),
            "{topic}: the client saw the run's end"
        );

        // What protobufjs decoded from the advertised schema is what prost decodes from the
        // file's bytes.
        for (m, (_, data)) in messages.iter().zip(&received).step_by(97) {
            let decoded = &m["decoded"];
            match topic {
                "/arm/pid/output" => {
                    let want = mm::wire::PidOutput::decode(&data[..]).unwrap();
                    assert_eq!(decoded["first_step"], want.first_step.to_string());
                    assert_eq!(floats(&decoded["torque_nm"]), want.torque_nm);
                }
                "/plant/state" => {
                    let want = mm::wire::PlantState::decode(&data[..]).unwrap();
                    assert_eq!(decoded["first_step"], want.first_step.to_string());
                    assert_eq!(floats(&decoded["q_rad"]), want.q_rad);
                    assert_eq!(floats(&decoded["heading_rad"]), want.heading_rad);
                }
                _ => {
                    let want = foxglove::messages::FrameTransforms::decode(&data[..]).unwrap();
                    let got = decoded["transforms"].as_array().unwrap();
                    assert_eq!(got.len(), want.transforms.len());
                    for (g, w) in got.iter().zip(&want.transforms) {
                        assert_eq!(g["child_frame_id"], w.child_frame_id);
                        let x = w.translation.as_ref().unwrap().x;
                        assert_eq!(g["translation"]["x"].as_f64().unwrap(), x);
                    }
                }
            }
        }
    }
    // The pid output is one message per arm step, timed by its step.
    let pid = &saw["topics"]["/arm/pid/output"]["messages"][0];
    let step: u64 = pid["decoded"]["first_step"].as_str().unwrap().parse().unwrap();
    let log_time: u64 = pid["logTime"].as_str().unwrap().parse().unwrap();
    assert_eq!(log_time, epoch + step * 1_000_000);

    let share = share_received(&in_file(&bytes, "/arm/pid/output"), &sdk_received, "sdk");
    eprintln!(
        "sdk client /arm/pid/output: {} messages, {:.1} %",
        sdk_received.len(),
        100.0 * share
    );
    assert!(share >= 0.95, "sdk client: {:.1} %", 100.0 * share);
    // At real time, the 4 s run took at least about that long.
    assert!(run_wall >= Duration::from_millis(3900), "{run_wall:?}");
    replays(&file);
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Standard base64 (what Node's `Buffer.toString("base64")` writes), decoded.
fn base64_decode(text: &str) -> Vec<u8> {
    let value = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    } as u32;
    let mut out = Vec::with_capacity(text.len() * 3 / 4);
    for group in text.trim_end_matches('=').as_bytes().chunks(4) {
        let bits = group.iter().fold(0u32, |acc, &c| (acc << 6) | value(c)) << (6 * (4 - group.len()));
        out.extend_from_slice(&bits.to_be_bytes()[1..group.len()]);
    }
    out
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

#[test]
fn the_server_answers_each_protocol_name_a_client_may_offer() {
    let dir = scratch("names");
    let file = dir.join("names.mcap");
    let (child, url, stdout) = start(&file, "0", &["--wait"]);
    // The published protocol's name alone (what @foxglove/ws-protocol offers), the SDK's names,
    // and the preference when several are offered: the newest the client knows.
    for (offer, answer) in [
        ("foxglove.websocket.v1", "foxglove.websocket.v1"),
        ("foxglove.sdk.v1", "foxglove.sdk.v1"),
        ("foxglove.websocket.v1, foxglove.sdk.v1", "foxglove.sdk.v1"),
        ("foxglove.websocket.v1, foxglove.sdk.v1.1", "foxglove.sdk.v1.1"),
    ] {
        let mut ws = connect_offering(&url, offer, answer);
        let Message::Text(first) = ws.read().unwrap() else {
            panic!("{offer}: not text first")
        };
        let first: serde_json::Value = serde_json::from_str(&first).unwrap();
        assert_eq!(first["op"], "serverInfo", "{offer}");
    }
    // A name the server does not speak is refused at the handshake.
    let mut request = url.as_str().into_client_request().unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.websocket.v2".parse().unwrap());
    match tungstenite::connect(request) {
        Err(tungstenite::Error::Http(response)) => assert_eq!(response.status(), 400),
        other => panic!("expected 400, got {:?}", other.map(|(_, r)| r.status())),
    }
    interrupt(&child);
    finish(child, stdout);
}
