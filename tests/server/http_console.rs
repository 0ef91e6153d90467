//! The operator console (`GET /`): its assets are served by the binary with nothing from
//! outside, and a real headless Chromium, driven over WebDriver (chromedriver), loads it
//! without console errors, shows the three panels and the colour bar after an upload, and
//! runs a short frame sequence through `/stream` live. Screenshots of each state are kept in
//! a temporary folder whose path the test prints.
//!
//! `AQUADEPTH_BROWSER=firefox` runs the same test in headless Firefox over geckodriver
//! (Debian's `firefox-esr`; `cargo install geckodriver`, which Debian does not package), so
//! the suite stays on Chromium alone and Firefox is checked on demand (docs/http.md).

use crate::http_support::{Server, gt_png16_mm, npy_f32, png, scene, scene_depth};

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use std::panic::AssertUnwindSafe;

use fantoccini::{Client, ClientBuilder, Locator};
use futures_util::FutureExt;
use serde_json::{Value, json};

const ASSETS: [(&str, &str); 3] = [
    ("/", "text/html; charset=utf-8"),
    ("/console/console.js", "text/javascript; charset=utf-8"),
    ("/console/console.css", "text/css; charset=utf-8"),
];

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_console_and_its_assets_come_from_the_binary_and_reference_nothing_outside() {
    // With keys configured the page still loads: it asks for the key itself.
    let s = Server::start_with_keys("k3y\n", &[]).await;
    let mut total = 0;
    for (path, content_type) in ASSETS {
        let res = s.client.get(s.url(path)).send().await.unwrap();
        assert_eq!(res.status(), 200, "{path}");
        assert_eq!(res.headers()["content-type"], content_type, "{path}");
        let csp = res.headers()["content-security-policy"].to_str().unwrap();
        assert!(csp.contains("default-src 'none'"), "{csp}");
        assert!(csp.contains("connect-src 'self'"), "{csp}");
        let text = res.text().await.unwrap();
        total += text.len();
        for outside in [
            "http://",
            "https://",
            "src=\"//",
            "href=\"//",
            "url(",
            "@import",
        ] {
            assert!(!text.contains(outside), "{path} references {outside:?}");
        }
    }
    assert!(total < 200 * 1024, "the console weighs {total} bytes");
    let page = s.get_text("/").await;
    for asset in ["/console/console.js", "/console/console.css"] {
        assert!(page.contains(asset), "the page loads {asset}");
    }
    // The API behind it still needs the key.
    let res = s.client.get(s.url("/models")).send().await.unwrap();
    assert_eq!(res.status(), 401);
}

/// A free TCP port on the loopback interface (for chromedriver).
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn find_program(names: &[&str]) -> PathBuf {
    // Debian's places (chromedriver may be outside PATH), then PATH, then cargo's bin folder.
    let mut dirs: Vec<PathBuf> = ["/usr/bin", "/usr/lib/chromium", "/usr/local/bin"]
        .map(PathBuf::from)
        .into();
    dirs.extend(
        std::env::var_os("PATH")
            .iter()
            .flat_map(std::env::split_paths),
    );
    dirs.extend(std::env::var_os("HOME").map(|h| Path::new(&h).join(".cargo/bin")));
    for name in names {
        for dir in &dirs {
            let p = dir.join(name);
            if p.is_file() {
                return p;
            }
        }
    }
    panic!(
        "{names:?} not found: install Debian's chromium and chromium-driver \
         (scripts/test.sh does: apt-get install -y chromium chromium-driver), or for \
         AQUADEPTH_BROWSER=firefox Debian's firefox-esr and `cargo install geckodriver`"
    );
}

/// Which browser drives the console test (`AQUADEPTH_BROWSER`, default Chromium).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Browser {
    Chromium,
    Firefox,
}

impl Browser {
    fn from_env() -> Browser {
        match std::env::var("AQUADEPTH_BROWSER").as_deref() {
            Ok("firefox") => Browser::Firefox,
            Ok("chromium") | Err(_) => Browser::Chromium,
            Ok(other) => panic!("AQUADEPTH_BROWSER is chromium or firefox, not {other:?}"),
        }
    }

    fn driver(self) -> &'static str {
        match self {
            Browser::Chromium => "chromedriver",
            Browser::Firefox => "geckodriver",
        }
    }
}

/// The WebDriver server, killed when dropped.
struct Driver {
    child: Child,
    url: String,
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn start_driver(browser: Browser) -> Driver {
    let port = free_port();
    let child = Command::new(find_program(&[browser.driver()]))
        .arg(format!("--port={port}"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("the WebDriver server starts");
    let driver = Driver {
        child,
        url: format!("http://127.0.0.1:{port}"),
    };
    let start = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the WebDriver server never listened"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    driver
}

async fn start_browser(browser: Browser, driver: &Driver, profile: &Path) -> Client {
    let caps = match browser {
        Browser::Chromium => json!({
            "browserName": "chrome",
            "goog:chromeOptions": {
                "binary": find_program(&["chromium", "chromium-browser"]),
                "args": [
                    "--headless=new",
                    "--no-sandbox",
                    "--disable-gpu",
                    "--disable-dev-shm-usage",
                    "--disable-background-networking",
                    "--disable-component-update",
                    "--disable-sync",
                    "--no-first-run",
                    "--no-default-browser-check",
                    "--window-size=1400,1000",
                    format!("--user-data-dir={}", profile.display()),
                ],
            },
            "goog:loggingPrefs": { "browser": "ALL" },
        }),
        Browser::Firefox => {
            std::fs::create_dir_all(profile).unwrap();
            json!({
                "browserName": "firefox",
                "moz:firefoxOptions": {
                    "binary": find_program(&["firefox-esr", "firefox"]),
                    "args": ["-headless", "--width=1400", "--height=1000", "-profile", profile],
                    // Offline: no update checks, telemetry or first-run pages.
                    "prefs": {
                        "app.update.enabled": false,
                        "browser.shell.checkDefaultBrowser": false,
                        "datareporting.policy.dataSubmissionEnabled": false,
                        "toolkit.telemetry.enabled": false,
                        "network.captive-portal-service.enabled": false,
                    },
                },
            })
        }
    };
    let Value::Object(caps) = caps else {
        unreachable!()
    };
    ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
        .capabilities(caps)
        .connect(&driver.url)
        .await
        .unwrap_or_else(|e| panic!("a {browser:?} session: {e}"))
}

/// The page's errors: Chromium's console entries of level SEVERE (chromedriver's log
/// endpoint), plus, in every browser, the script errors and unhandled rejections the page
/// itself collects in `window.aquadepthErrors` (geckodriver has no log endpoint).
async fn page_errors(browser: Browser, driver: &Driver, client: &Client) -> Vec<Value> {
    let mut out = Vec::new();
    if browser == Browser::Chromium {
        let id = client.session_id().await.unwrap().expect("a session id");
        let res = reqwest::Client::builder()
            .no_proxy()
            .build()
            .unwrap()
            .post(format!("{}/session/{id}/se/log", driver.url))
            .json(&json!({ "type": "browser" }))
            .send()
            .await
            .unwrap();
        assert_eq!(res.status(), 200, "chromedriver's log endpoint");
        let body: Value = res.json().await.unwrap();
        let log = body["value"].as_array().cloned().unwrap_or_default();
        out.extend(log.into_iter().filter(|e| e["level"] == "SEVERE"));
    }
    match js(client, "return window.aquadepthErrors;").await {
        Value::Array(list) => out.extend(list),
        other => panic!("the console script did not run: aquadepthErrors is {other}"),
    }
    out
}

async fn js(browser: &Client, script: &str) -> Value {
    browser.execute(script, vec![]).await.unwrap()
}

/// Poll `script` until it returns true.
async fn wait_until(browser: &Client, what: &str, script: &str, limit: Duration) {
    let start = Instant::now();
    loop {
        if js(browser, script).await == Value::Bool(true) {
            return;
        }
        if start.elapsed() > limit {
            let error = js(
                browser,
                "return document.getElementById('error').textContent",
            )
            .await;
            panic!("timed out waiting for {what} (page error box: {error})");
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

async fn screenshot(browser: &Client, dir: &Path, name: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, browser.screenshot().await.unwrap()).unwrap();
    println!("screenshot: {}", path.display());
    path
}

/// Standard base64 (what the page's `btoa` writes) to bytes.
fn base64_decode(text: &str) -> Vec<u8> {
    let value = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    };
    let mut out = Vec::new();
    for chunk in text.as_bytes().chunks(4) {
        let digits: Vec<u8> = chunk
            .iter()
            .filter(|&&c| c != b'=')
            .map(|&c| value(c))
            .collect();
        let n = digits
            .iter()
            .fold(0u32, |acc, &d| (acc << 6) | u32::from(d))
            << (6 * (4 - digits.len()));
        out.extend_from_slice(&n.to_be_bytes()[1..digits.len()]);
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn headless_browser_uploads_an_image_and_runs_a_live_stream() {
    let kind = Browser::from_env();
    // A camera source waits on its UDP port (costing nothing) until the Camera step sends to it.
    let cam_port = crate::http_sources::free_udp_port();
    let cam = format!("cam=udp://127.0.0.1:{cam_port},mode=enhance,method=whitebalance");
    let s = Server::start(&["--workers", "1", "--source", &cam, "--source-stall-s", "1"]).await;
    let driver = start_driver(kind).await;
    // Kept after the test so the screenshots can be looked at.
    let dir = tempfile::Builder::new()
        .prefix("aquadepth-console-")
        .tempdir()
        .unwrap()
        .keep();
    let profile = dir.join("profile");
    let browser = start_browser(kind, &driver, &profile).await;

    // Catch a failed assertion so the browser is closed (killing the driver alone would
    // leave the browser running), then fail with it.
    let result = AssertUnwindSafe(async {
        browser.goto(&s.url("/")).await.unwrap();
        wait_until(
            &browser,
            "readiness",
            "return document.getElementById('ready').dataset.state === 'ready'",
            Duration::from_secs(30),
        )
        .await;
        let models = js(&browser, "return document.getElementById('models-state').textContent").await;
        assert!(models.as_str().unwrap().contains("prior"), "{models}");
        screenshot(&browser, &dir, "1-loaded.png").await;

        // Upload: the image and its ground truth (16-bit PNG in millimetres).
        let (w, h) = (240u32, 180u32);
        let image_path = dir.join("scene.png");
        std::fs::write(&image_path, png(&scene(w, h))).unwrap();
        let gt_path = dir.join("scene-gt.png");
        std::fs::write(&gt_path, gt_png16_mm(w, h)).unwrap();
        browser
            .find(Locator::Id("gt-file"))
            .await
            .unwrap()
            .send_keys(gt_path.to_str().unwrap())
            .await
            .unwrap();
        browser
            .find(Locator::Id("gt-scale"))
            .await
            .unwrap()
            .send_keys("0.001")
            .await
            .unwrap();
        // Picking the image runs it.
        browser
            .find(Locator::Id("image-file"))
            .await
            .unwrap()
            .send_keys(image_path.to_str().unwrap())
            .await
            .unwrap();
        wait_until(
            &browser,
            "three decoded panels and the metrics table",
            "const ok = (id) => { const i = document.getElementById(id); return i.complete && i.naturalWidth > 0; };
             return ok('img-original') && ok('img-enhanced') && ok('img-depth')
               && !document.getElementById('metrics').hidden;",
            Duration::from_secs(60),
        )
        .await;
        let sizes = js(
            &browser,
            "return ['img-original', 'img-enhanced', 'img-depth'].map((id) => {
               const i = document.getElementById(id); return [i.naturalWidth, i.naturalHeight]; });",
        )
        .await;
        assert_eq!(sizes, json!([[w, h], [w, h], [w, h]]), "decoded panel sizes");
        let unit = js(&browser, "return document.getElementById('cb-unit').textContent").await;
        assert!(
            unit.as_str().unwrap().contains("relative inverse depth"),
            "colour bar unit: {unit}"
        );
        let ticks = js(
            &browser,
            "return ['cb-min', 'cb-max'].map((id) => parseFloat(document.getElementById(id).textContent));",
        )
        .await;
        let (lo, hi) = (ticks[0].as_f64().unwrap(), ticks[1].as_f64().unwrap());
        assert!(0.0 <= lo && lo < hi && hi <= 1.0, "colour bar range {ticks}");
        let rows = js(
            &browser,
            "return [...document.querySelectorAll('#metrics tbody tr')].map((r) => r.cells[0].textContent);",
        )
        .await;
        assert_eq!(rows, json!(["none", "ghe", "unsharp", "fusion"]));
        let stages = js(
            &browser,
            "return document.querySelectorAll('#timings tbody tr').length;",
        )
        .await;
        assert_eq!(stages, 7, "one row per Server-Timing stage");
        screenshot(&browser, &dir, "2-upload.png").await;

        // The menus are the server's own: the enums of its OpenAPI document, nothing else.
        let doc: Value = s.client.get(s.url("/openapi.json")).send().await.unwrap().json().await.unwrap();
        for (select, schema) in [("method", "Method"), ("refine", "Refine"), ("points-method", "PointsMethodName")] {
            let options = js(
                &browser,
                &format!("return [...document.querySelectorAll('#{select} option')].map((o) => o.value);"),
            )
            .await;
            assert_eq!(options, doc["components"]["schemas"][schema]["enum"], "{select}");
        }
        // seathru: a depth map gives the restored frame with its fit summary.
        browser
            .find(Locator::Css("#method option[value='seathru']"))
            .await
            .unwrap()
            .click()
            .await
            .unwrap();
        let depth_path = dir.join("scene-depth.npy");
        let depth: Vec<f32> = (0..h)
            .flat_map(|y| (0..w).map(move |x| scene_depth(x, y, w, h)))
            .collect();
        std::fs::write(&depth_path, npy_f32(w, h, &depth)).unwrap();
        browser
            .find(Locator::Id("range-depth"))
            .await
            .unwrap()
            .send_keys(depth_path.to_str().unwrap())
            .await
            .unwrap();
        browser.find(Locator::Id("run")).await.unwrap().click().await.unwrap();
        wait_until(
            &browser,
            "the seathru fit summary",
            "return !document.getElementById('restore-fit').hidden
               && document.getElementById('enh-method').textContent === '(seathru)';",
            Duration::from_secs(60),
        )
        .await;
        let fit = js(&browser, "return document.getElementById('restore-fit').textContent").await;
        assert!(fit.as_str().unwrap().contains("range from depth"), "{fit}");
        let enhanced = js(
            &browser,
            "const i = document.getElementById('img-enhanced'); return [i.naturalWidth, i.naturalHeight];",
        )
        .await;
        assert_eq!(enhanced, json!([w, h]));
        screenshot(&browser, &dir, "3-seathru.png").await;

        // refine=mask: the mask input appears with it, and the depth panel is made with it.
        assert_eq!(
            js(&browser, "return document.getElementById('mask-input').hidden;").await,
            true
        );
        browser
            .find(Locator::Css("#refine option[value='mask']"))
            .await
            .unwrap()
            .click()
            .await
            .unwrap();
        assert_eq!(
            js(&browser, "return document.getElementById('mask-input').hidden;").await,
            false
        );
        let mask_path = dir.join("scene-mask.png");
        image::GrayImage::from_fn(w, h, |x, _| image::Luma([if x < w / 2 { 0 } else { 255 }]))
            .save(&mask_path)
            .unwrap();
        browser
            .find(Locator::Id("mask-file"))
            .await
            .unwrap()
            .send_keys(mask_path.to_str().unwrap())
            .await
            .unwrap();
        js(&browser, "document.getElementById('img-depth').removeAttribute('src'); return 0;").await;
        browser.find(Locator::Id("run")).await.unwrap().click().await.unwrap();
        wait_until(
            &browser,
            "the depth panel refined with the mask",
            "const i = document.getElementById('img-depth');
             return i.getAttribute('src') && i.complete && i.naturalWidth > 0
               && document.getElementById('error').hidden;",
            Duration::from_secs(60),
        )
        .await;

        screenshot(&browser, &dir, "4-mask.png").await;
        browser
            .find(Locator::Css("#refine option[value='guided']"))
            .await
            .unwrap()
            .click()
            .await
            .unwrap();

        // A TIFF (which browsers do not display): the original panel shows what the server
        // decoded, with its size; ancuti is offered and works.
        browser
            .find(Locator::Css("#method option[value='ancuti']"))
            .await
            .unwrap()
            .click()
            .await
            .unwrap();
        let tiff_path = dir.join("scene.tiff");
        let mut tiff = std::io::Cursor::new(Vec::new());
        scene(w, h).write_to(&mut tiff, image::ImageFormat::Tiff).unwrap();
        std::fs::write(&tiff_path, tiff.into_inner()).unwrap();
        js(&browser, "for (const id of ['img-original', 'img-depth']) document.getElementById(id).removeAttribute('src'); return 0;").await;
        browser
            .find(Locator::Id("image-file"))
            .await
            .unwrap()
            .send_keys(tiff_path.to_str().unwrap())
            .await
            .unwrap();
        wait_until(
            &browser,
            "the TIFF's original panel",
            "const i = document.getElementById('img-original');
             return i.getAttribute('src') && i.complete && i.naturalWidth > 0
               && document.getElementById('orig-size').textContent !== ''
               && document.getElementById('enh-method').textContent === '(ancuti)';",
            Duration::from_secs(60),
        )
        .await;
        let size = js(&browser, "return document.getElementById('orig-size').textContent").await;
        assert_eq!(size, json!(format!("({w}×{h})")));

        // Range points: the depth panel turns metric, says how many points it rests on and
        // shows them as dots that can be hidden.
        let points_path = dir.join("scene-points.csv");
        let mut csv = String::from("row,column,depth\n");
        let mut n_points = 0;
        for y in (5..h).step_by(20) {
            for x in (5..w).step_by(20) {
                csv.push_str(&format!("{y},{x},{}\n", scene_depth(x, y, w, h)));
                n_points += 1;
            }
        }
        std::fs::write(&points_path, &csv).unwrap();
        browser
            .find(Locator::Id("range-points"))
            .await
            .unwrap()
            .send_keys(points_path.to_str().unwrap())
            .await
            .unwrap();
        browser.find(Locator::Id("run")).await.unwrap().click().await.unwrap();
        wait_until(
            &browser,
            "the metric colour bar",
            "return document.getElementById('cb-unit').textContent.includes('metres')
               && !document.getElementById('points-info').hidden
               && !document.getElementById('points-overlay').hidden;",
            Duration::from_secs(60),
        )
        .await;
        let info = js(&browser, "return document.getElementById('points-info').textContent").await;
        assert!(info.as_str().unwrap().contains("points used"), "{info}");
        let dots = js(&browser, "return Number(document.getElementById('points-overlay').dataset.points)").await;
        assert_eq!(dots, json!(n_points));
        let near = js(&browser, "return document.getElementById('cb-min').textContent").await;
        assert!(near.as_str().unwrap().ends_with("m · near"), "{near}");
        screenshot(&browser, &dir, "5-points.png").await;
        browser.find(Locator::Id("points-toggle")).await.unwrap().click().await.unwrap();
        assert_eq!(
            js(&browser, "return document.getElementById('points-overlay').hidden").await,
            true
        );

        // Downloads are the API's bytes: the depth map in npy and the enhanced PNG.
        let prepared = |kind: &str| {
            format!(
                "const done = arguments[arguments.length - 1];
                 window.aquadepthPrepare('{kind}').then(done, (e) => done({{ error: String(e) }}));"
            )
        };
        let got = browser.execute_async(&prepared("depth-npy"), vec![]).await.unwrap();
        assert_eq!(got["name"], "scene-depth.npy", "{got}");
        let bytes = |v: &Value| base64_decode(v["base64"].as_str().expect("base64 bytes"));
        let form = reqwest::multipart::Form::new()
            .part("image", reqwest::multipart::Part::bytes(std::fs::read(&tiff_path).unwrap()))
            .part("points", reqwest::multipart::Part::bytes(csv.into_bytes()));
        let api = s
            .client
            .post(s.url("/depth?format=npy&model=prior&enhance=ancuti&refine=guided&points_method=robust"))
            .multipart(form)
            .send()
            .await
            .unwrap();
        assert_eq!(api.status(), 200);
        assert_eq!(bytes(&got), api.bytes().await.unwrap().to_vec(), "the npy download");
        let got = browser.execute_async(&prepared("enhanced"), vec![]).await.unwrap();
        let api = s
            .client
            .post(s.url("/enhance?method=ancuti&format=png"))
            .header("content-type", "image/tiff")
            .body(std::fs::read(&tiff_path).unwrap())
            .send()
            .await
            .unwrap();
        assert_eq!(bytes(&got), api.bytes().await.unwrap().to_vec(), "the PNG download");

        // Live: eight frames, offered as fast as possible at one worker. Frame 0 is large so
        // the worker is busy while the others arrive: some are dropped, the last answered.
        browser.find(Locator::Id("tab-live")).await.unwrap().click().await.unwrap();
        let frames = dir.join("frames");
        std::fs::create_dir_all(&frames).unwrap();
        let mut paths = Vec::new();
        for i in 0..8u32 {
            let img = if i == 0 { scene(2400, 1800) } else { scene(320, 240) };
            let p = frames.join(format!("frame-{i:02}.png"));
            std::fs::write(&p, png(&img)).unwrap();
            paths.push(p.to_str().unwrap().to_owned());
        }
        browser
            .find(Locator::Id("frames-file"))
            .await
            .unwrap()
            .send_keys(&paths.join("\n"))
            .await
            .unwrap();
        browser
            .find(Locator::Css("#fps option[value='0']"))
            .await
            .unwrap()
            .click()
            .await
            .unwrap();
        browser.find(Locator::Id("live-start")).await.unwrap().click().await.unwrap();
        wait_until(
            &browser,
            "the live run to finish",
            "return document.getElementById('live-state').textContent === 'done';",
            Duration::from_secs(120),
        )
        .await;
        let counts = js(
            &browser,
            "return ['live-sent', 'live-answered', 'live-dropped', 'live-failed']
               .map((id) => Number(document.getElementById(id).textContent));",
        )
        .await;
        let n = |i: usize| counts[i].as_u64().unwrap();
        let (sent, answered, dropped, failed) = (n(0), n(1), n(2), n(3));
        assert_eq!(sent, 8, "{counts}");
        assert_eq!(failed, 0, "{counts}");
        assert!(answered >= 2 && dropped >= 1, "answered and dropped: {counts}");
        assert_eq!(answered + dropped, sent, "{counts}");
        let last = js(&browser, "return document.getElementById('live-frame').textContent").await;
        assert_eq!(last, "#7", "the last frame is answered");
        let out = js(
            &browser,
            "const i = document.getElementById('live-out'); return [i.naturalWidth, i.naturalHeight];",
        )
        .await;
        assert_eq!(out, json!([320, 240]));
        let recorded = js(&browser, "return Number(document.getElementById('record-count').textContent)").await;
        assert_eq!(recorded, json!(answered), "every answer is kept (under the last-N limit)");
        screenshot(&browser, &dir, "6-live.png").await;

        // Camera: the feed the server pulls itself, listed and watched.
        let _sender = crate::http_sources::Sender::start(cam_port);
        browser.find(Locator::Id("tab-camera")).await.unwrap().click().await.unwrap();
        wait_until(
            &browser,
            "the camera source live in the list",
            "const c = document.querySelector('#cameras .source-state'); return !!c && c.dataset.state === 'live';",
            Duration::from_secs(20),
        )
        .await;
        browser
            .find(Locator::Css("#cameras button[data-watch='cam']"))
            .await
            .unwrap()
            .click()
            .await
            .unwrap();
        wait_until(
            &browser,
            "three watched frames",
            "return window.aquadepthCamera.received >= 3",
            Duration::from_secs(20),
        )
        .await;
        let shown = js(
            &browser,
            "const i = document.getElementById('camera-out'); \
             return [i.naturalWidth, i.naturalHeight, window.aquadepthCamera.last.source, \
                     window.aquadepthCamera.last.mode, document.getElementById('camera-caption').textContent];",
        )
        .await;
        let shown = shown.as_array().unwrap();
        assert_eq!(shown[..4], [json!(160), json!(120), json!("cam"), json!("enhance")], "{shown:?}");
        assert!(shown[4].as_str().unwrap().contains("160×120"), "{shown:?}");
        screenshot(&browser, &dir, "7-camera.png").await;

        let errors = page_errors(kind, &driver, &browser).await;
        assert!(errors.is_empty(), "page errors in {kind:?}: {errors:#?}");
    })
    .catch_unwind()
    .await;
    let _ = browser.close().await;
    drop(driver);
    let _ = std::fs::remove_dir_all(&profile);
    println!("console screenshots ({kind:?}) in {}", dir.display());
    if let Err(panic) = result {
        std::panic::resume_unwind(panic);
    }
}
