//! `aquadepth client enhance|depth` (the real binary, as a child process) against in-process
//! servers: an overloaded, key-protected server loses no frame and the retries match its
//! 503s; outputs equal the offline CLI's; resume sends nothing; a killed run leaves no
//! partial file; a wrong key stops at once; a server that is down fails fast; a corrupt
//! input fails alone with the server's detail.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use crate::http_support::{Server, png, scene};
use aquadepth::cli::{Cli, Command};
use clap::Parser;

const BIN: &str = env!("CARGO_BIN_EXE_aquadepth");

/// What a client run printed and how it ended.
struct Run {
    code: i32,
    summary: serde_json::Value,
    stderr: String,
}

async fn client(args: &[&str]) -> Run {
    let out = tokio::process::Command::new(BIN)
        .arg("client")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .await
        .expect("the client runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let summary = stdout
        .lines()
        .last()
        .and_then(|l| serde_json::from_str(l).ok())
        .unwrap_or(serde_json::Value::Null);
    Run {
        code: out.status.code().unwrap_or(-1),
        summary,
        stderr,
    }
}

/// `n` distinct frames `w × h` in `dir/frames` (one in a subfolder, to check mirroring).
fn frames(dir: &Path, n: usize, w: u32, h: u32) -> Vec<PathBuf> {
    let root = dir.join("frames");
    std::fs::create_dir_all(root.join("sub")).unwrap();
    (0..n)
        .map(|i| {
            let rel = if i == 0 {
                "sub/f00.png".to_owned()
            } else {
                format!("f{i:02}.png")
            };
            let p = root.join(rel);
            std::fs::write(&p, png(&scene(w + i as u32, h))).unwrap();
            p
        })
        .collect()
}

/// The offline CLI's output for one input (`aquadepth enhance|depth IN -o OUT`).
fn offline(sub: &str, input: &Path, out: &Path, extra: &[&str]) -> Vec<u8> {
    let mut argv: Vec<String> = vec![
        "aquadepth".into(),
        sub.into(),
        input.to_str().unwrap().into(),
        "-o".into(),
        out.to_str().unwrap().into(),
    ];
    argv.extend(extra.iter().map(|s| s.to_string()));
    // On a thread of its own: the offline depth command starts its own runtime.
    std::thread::spawn(move || match Cli::try_parse_from(argv).unwrap().command {
        Command::Enhance(a) => aquadepth::cli::enhance::run(a).unwrap(),
        Command::Depth(a) => aquadepth::cli::depth::run(a).unwrap(),
        _ => unreachable!(),
    })
    .join()
    .unwrap();
    std::fs::read(out).unwrap()
}

/// Where the client writes `input`'s output.
fn mirrored(dir: &Path, input: &Path, ext: &str) -> PathBuf {
    let rel = input.strip_prefix(dir.join("frames")).unwrap();
    dir.join("out").join(rel).with_extension(ext)
}

/// Sum of `aquadepth_http_requests_total` for `endpoint` (and `status`, if given).
async fn served(s: &Server, endpoint: &str, status: Option<u16>) -> u64 {
    served_with_key(s, endpoint, status, "").await
}

async fn served_with_key(s: &Server, endpoint: &str, status: Option<u16>, key: &str) -> u64 {
    let text = s
        .client
        .get(s.url("/metrics"))
        .bearer_auth(key)
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    text.lines()
        .filter(|l| l.starts_with("aquadepth_http_requests_total{"))
        .filter(|l| l.contains(&format!("endpoint=\"{endpoint}\"")))
        .filter(|l| status.is_none_or(|s| l.contains(&format!("status=\"{s}\""))))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum::<f64>() as u64
}

fn files_in(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(files_in(&p));
        } else {
            out.push(p);
        }
    }
    out.sort();
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_overloaded_keyed_server_loses_no_frame_and_the_retries_are_its_503s() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("key"), "# the station's key\nstation-key\n").unwrap();
    let s = Server::start_with_keys(
        "station-key\n",
        &["--workers", "1", "--queue-capacity", "1"],
    )
    .await;
    let inputs = frames(d, 10, 320, 240);
    let out = d.join("out");
    let run = client(&[
        "enhance",
        "--server",
        &s.base,
        "--api-key-file",
        d.join("key").to_str().unwrap(),
        "--concurrency",
        "4",
        "-o",
        out.to_str().unwrap(),
        d.join("frames").to_str().unwrap(),
    ])
    .await;
    assert_eq!(run.code, 0, "{}", run.stderr);
    let sum = &run.summary;
    assert_eq!(sum["done"], 10, "{sum}");
    assert_eq!(sum["failed"].as_array().unwrap().len(), 0, "{sum}");
    let (requests, retries) = (
        sum["requests"].as_u64().unwrap(),
        sum["retries"].as_u64().unwrap(),
    );
    // Four at once against one running + one waiting slot: the first burst is refused.
    assert!(retries >= 1, "{sum}");
    assert_eq!(requests, 10 + retries, "{sum}");
    assert!(requests <= 30, "no retry storm: {sum}");
    let served = |status| served_with_key(&s, "/enhance", Some(status), "station-key");
    assert_eq!(served(503).await, retries, "{sum}");
    assert_eq!(served(200).await, 10);
    for input in &inputs {
        let got = std::fs::read(mirrored(d, input, "png")).expect("every output arrives");
        let want = offline("enhance", input, &d.join("offline.png"), &[]);
        assert!(
            got == want,
            "{} differs from the offline CLI's",
            input.display()
        );
    }
    assert!(
        files_in(&out)
            .iter()
            .all(|p| p.extension().unwrap() == "png"),
        "no temporary left: {:?}",
        files_in(&out)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn depth_outputs_match_the_offline_cli_and_a_resumed_run_sends_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let s = Server::start(&["--workers", "2"]).await;
    let inputs = frames(d, 3, 64, 48);
    let out = d.join("out");
    let folder = d.join("frames");
    let args = [
        "depth",
        "--server",
        &s.base,
        "--enhance",
        "ghe",
        "--sidecar",
        "-o",
        out.to_str().unwrap(),
        folder.to_str().unwrap(),
    ];
    let run = client(&args).await;
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert_eq!(run.summary["done"], 3, "{}", run.summary);
    for input in &inputs {
        let path = mirrored(d, input, "png");
        let want = offline("depth", input, &d.join("o.png"), &["--enhance", "ghe"]);
        assert!(std::fs::read(&path).unwrap() == want, "{}", input.display());
        let side: serde_json::Value =
            serde_json::from_slice(&std::fs::read(format!("{}.json", path.display())).unwrap())
                .unwrap();
        assert_eq!(side["depth"]["model"], "prior", "{side}");
        assert_eq!(side["depth"]["convention"], "inverse-relative", "{side}");
        assert!(side["depth"]["scale"].as_f64().is_some(), "{side}");
        assert_eq!(side["content_type"], "image/png", "{side}");
    }
    let before = served(&s, "/depth", None).await;
    assert_eq!(before, 3);

    let again = client(&args).await;
    assert_eq!(again.code, 0, "{}", again.stderr);
    assert_eq!(again.summary["skipped"], 3, "{}", again.summary);
    assert_eq!(again.summary["done"], 0);
    assert_eq!(again.summary["requests"], 0);
    assert_eq!(
        served(&s, "/depth", None).await,
        before,
        "resume sent nothing"
    );

    // Without the sidecar asked for, a missing sidecar does not matter; with it, it is redone.
    std::fs::remove_file(format!("{}.json", mirrored(d, &inputs[1], "png").display())).unwrap();
    let redo = client(&args).await;
    assert_eq!(redo.summary["done"], 1, "{}", redo.summary);
    assert_eq!(redo.summary["skipped"], 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_run_leaves_no_partial_file_and_the_rerun_completes() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let s = Server::start(&["--workers", "1"]).await;
    let inputs = frames(d, 8, 640, 480);
    let out = d.join("out");
    let folder = d.join("frames");
    let args = [
        "client",
        "enhance",
        "--server",
        &s.base,
        "--concurrency",
        "1",
        "-o",
        out.to_str().unwrap(),
        folder.to_str().unwrap(),
    ];
    let mut child = tokio::process::Command::new(BIN)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t = Instant::now();
    // Outputs only: a hidden temporary caught mid-write is not one (the rerun removes it).
    let outputs = |dir: &Path| -> Vec<PathBuf> {
        files_in(dir)
            .into_iter()
            .filter(|p| !p.file_name().unwrap().to_str().unwrap().starts_with('.'))
            .collect()
    };
    while outputs(&out).is_empty() {
        assert!(t.elapsed() < Duration::from_secs(60), "no output appeared");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    child.kill().await.unwrap();
    let written = outputs(&out);
    assert!(written.len() < inputs.len(), "killed mid-way: {written:?}");
    for p in &written {
        let img = image::open(p).unwrap_or_else(|e| panic!("{} is partial: {e}", p.display()));
        assert_eq!(img.height(), 480);
    }

    let run = client(&args[1..]).await;
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert_eq!(
        run.summary["done"].as_u64().unwrap() + run.summary["skipped"].as_u64().unwrap(),
        inputs.len() as u64,
        "{}",
        run.summary
    );
    assert!(run.summary["skipped"].as_u64().unwrap() >= written.len() as u64);
    let all = files_in(&out);
    assert_eq!(all.len(), inputs.len(), "{all:?}");
    for input in &inputs {
        assert!(image::open(mirrored(d, input, "png")).is_ok());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wrong_key_shows_the_401_and_stops_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("wrong"), "wrong\n").unwrap();
    let s = Server::start_with_keys("right\n", &[]).await;
    frames(d, 12, 32, 24);
    let out = d.join("out");
    let run = client(&[
        "enhance",
        "--server",
        &s.base,
        "--api-key-file",
        d.join("wrong").to_str().unwrap(),
        "--concurrency",
        "2",
        "-o",
        out.to_str().unwrap(),
        d.join("frames").to_str().unwrap(),
    ])
    .await;
    assert_eq!(run.code, 1, "{}", run.stderr);
    assert!(
        run.stderr
            .contains("401 Unauthorized: the bearer token is not a valid API key"),
        "{}",
        run.stderr
    );
    let sum = &run.summary;
    let failed = sum["failed"].as_array().unwrap();
    // At most the requests in flight: --concurrency 2 plus --ahead 1.
    assert!(!failed.is_empty() && failed.len() <= 3, "{sum}");
    assert_eq!(failed[0]["status"], 401, "{sum}");
    assert_eq!(
        sum["not_sent"].as_u64().unwrap() + failed.len() as u64,
        12,
        "{sum}"
    );
    assert_eq!(sum["retries"], 0, "{sum}");
    assert!(served_with_key(&s, "/enhance", Some(401), "right").await <= 3);
    assert!(files_in(&out).is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_server_that_is_down_is_a_clear_error_in_bounded_time() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    frames(d, 5, 32, 24);
    // A port that was just free: nothing listens on it.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let url = format!("http://127.0.0.1:{port}");
    let t = Instant::now();
    let run = client(&[
        "depth",
        "--server",
        &url,
        "-o",
        d.join("out").to_str().unwrap(),
        d.join("frames").to_str().unwrap(),
    ])
    .await;
    assert!(t.elapsed() < Duration::from_secs(15), "{:?}", t.elapsed());
    assert_eq!(run.code, 1, "{}", run.stderr);
    assert!(
        run.stderr.contains(&format!("cannot reach {url}/depth")),
        "{}",
        run.stderr
    );
    assert!(run.stderr.contains("Connection refused"), "{}", run.stderr);
    assert!(run.stderr.contains("retries"), "{}", run.stderr);
    assert!(run.summary["stopped"].is_string(), "{}", run.summary);
    assert_eq!(run.summary["done"], 0, "{}", run.summary);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_corrupt_input_fails_alone_with_the_servers_detail() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let s = Server::start(&[]).await;
    frames(d, 3, 40, 30);
    let good = png(&scene(40, 30));
    let corrupt = good[..good.len() / 2].to_vec();
    std::fs::write(d.join("frames/broken.png"), &corrupt).unwrap();
    let direct = s.post_png("/enhance", corrupt).await;
    let status = direct.status().as_u16();
    let detail = direct.json::<serde_json::Value>().await.unwrap()["detail"]
        .as_str()
        .unwrap()
        .to_owned();

    let run = client(&[
        "enhance",
        "--server",
        &s.base,
        "-o",
        d.join("out").to_str().unwrap(),
        d.join("frames").to_str().unwrap(),
    ])
    .await;
    assert_eq!(run.code, 1, "{}", run.stderr);
    let sum = &run.summary;
    assert_eq!(sum["done"], 3, "{sum}");
    let failed = sum["failed"].as_array().unwrap();
    assert_eq!(failed.len(), 1, "{sum}");
    assert!(failed[0]["input"].as_str().unwrap().ends_with("broken.png"));
    assert_eq!(failed[0]["status"], status);
    assert!(
        failed[0]["error"].as_str().unwrap().contains(&detail),
        "{sum}"
    );
    assert!(run.stderr.contains(&detail), "{}", run.stderr);
    assert!(!d.join("out/broken.png").exists());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn usage_errors_exit_2_before_anything_is_sent() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    frames(d, 1, 16, 16);
    let o = d.join("out");
    let f = d.join("frames");
    for args in [
        vec![
            "enhance",
            "--server",
            "http://127.0.0.1:9",
            "--method",
            "sharpen",
        ],
        vec!["depth", "--server", "http://127.0.0.1:9", "--format", "gif"],
        vec!["depth", "--server", "https://127.0.0.1:9"],
        vec![
            "depth",
            "--server",
            "http://127.0.0.1:9",
            "--concurrency",
            "0",
        ],
    ] {
        let mut a = args.clone();
        a.extend(["-o", o.to_str().unwrap(), f.to_str().unwrap()]);
        let run = client(&a).await;
        assert_eq!(run.code, 2, "{args:?}: {}", run.stderr);
        assert!(run.stderr.starts_with("error: "), "{}", run.stderr);
    }
    // Missing inputs is clap's own usage error.
    assert_eq!(
        client(&["enhance", "--server", "http://x", "-o", "o"])
            .await
            .code,
        2
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn evaluate_pairs_inputs_with_ground_truth_by_stem() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let s = Server::start(&[]).await;
    std::fs::create_dir_all(d.join("rgb")).unwrap();
    std::fs::create_dir_all(d.join("gt")).unwrap();
    for stem in ["0001", "0002", "0003"] {
        std::fs::write(d.join(format!("rgb/{stem}.png")), png(&scene(48, 36))).unwrap();
    }
    for stem in ["0001", "0002"] {
        std::fs::write(
            d.join(format!("gt/{stem}_depth.png")),
            crate::http_support::gt_png16_mm(48, 36),
        )
        .unwrap();
    }
    let run = client(&[
        "evaluate",
        "--server",
        &s.base,
        "--gt",
        d.join("gt").to_str().unwrap(),
        "--gt-scale",
        "0.001",
        "-o",
        d.join("out").to_str().unwrap(),
        d.join("rgb").to_str().unwrap(),
    ])
    .await;
    assert_eq!(run.code, 1, "one input has no ground truth: {}", run.stderr);
    assert_eq!(run.summary["done"], 2, "{}", run.summary);
    let failed = run.summary["failed"].as_array().unwrap();
    assert_eq!(failed.len(), 1);
    assert!(failed[0]["input"].as_str().unwrap().ends_with("0003.png"));
    assert!(
        failed[0]["error"]
            .as_str()
            .unwrap()
            .contains("no ground truth")
    );
    for stem in ["0001", "0002"] {
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(d.join(format!("out/{stem}.json"))).unwrap())
                .unwrap();
        assert_eq!(v["model"], "prior", "{v}");
        assert_eq!(v["valid_pixels"], 48 * 36, "{v}");
        assert!(v["abs_rel"].as_f64().is_some_and(|x| x.is_finite()), "{v}");
    }
}
