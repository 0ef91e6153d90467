//! Metric depth from range points over HTTP (SPEC §7): `/depth` and `/evaluate` with a
//! `points` part, the metric headers and png16 scale, and every malformed points input
//! answered with problem+json while the server keeps serving.

use crate::http_support::{Server, npy_f32, parse_npy_f32, png, problem, scene, scene_depth};
use reqwest::multipart::{Form, Part};

const W: u32 = 96;
const H: u32 = 72;

/// Points on a grid of the scene, in a 48×36 frame (half the image), as CSV.
fn grid_csv() -> String {
    let mut s = String::from("row,column,depth\n");
    for gy in 0..8 {
        for gx in 0..10 {
            let (x, y) = (2 + gx * 9, 2 + gy * 9);
            let d = scene_depth(x, y, W, H);
            s.push_str(&format!("{},{},{}\n", y as f64 / 2.0, x as f64 / 2.0, d));
        }
    }
    s
}

fn form(points: Option<(&str, Vec<u8>)>) -> Form {
    let mut f = Form::new().part(
        "image",
        Part::bytes(png(&scene(W, H)))
            .file_name("scene.png")
            .mime_str("image/png")
            .unwrap(),
    );
    if let Some((mime, bytes)) = points {
        f = f.part("points", Part::bytes(bytes).mime_str(mime).unwrap());
    }
    f
}

fn header(res: &reqwest::Response, name: &str) -> String {
    res.headers()
        .get(name)
        .unwrap_or_else(|| panic!("no {name}"))
        .to_str()
        .unwrap()
        .to_owned()
}

#[tokio::test]
async fn depth_with_points_is_metric_in_metres() {
    let s = Server::start(&[]).await;
    let res = s
        .client
        .post(s.url("/depth"))
        .query(&[("points_frame", "48x36"), ("format", "npy")])
        .multipart(form(Some(("text/csv", grid_csv().into_bytes()))))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    assert_eq!(header(&res, "x-depth-convention"), "metric");
    assert_eq!(header(&res, "x-points-used"), "80");
    assert_eq!(header(&res, "x-points-rejected"), "0");
    assert_eq!(header(&res, "x-points-method"), "robust");
    let (h, w, data) = parse_npy_f32(&res.bytes().await.unwrap());
    assert_eq!((w, h), (W as usize, H as usize));
    let mut rel = 0.0;
    for y in 0..H {
        for x in 0..W {
            let g = scene_depth(x, y, W, H);
            rel += ((data[(y * W + x) as usize] - g) / g).abs() as f64;
        }
    }
    let abs_rel = rel / f64::from(W * H);
    assert!(abs_rel < 0.08, "AbsRel {abs_rel}");

    // png16 of a metric map: 0.001 m per count.
    let res = s
        .client
        .post(s.url("/depth"))
        .query(&[("points_frame", "48x36"), ("points_method", "points-only")])
        .multipart(form(Some(("text/csv", grid_csv().into_bytes()))))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    assert_eq!(header(&res, "x-depth-scale"), "65.535");
    assert_eq!(header(&res, "x-points-method"), "points-only");
    let img = image::load_from_memory(&res.bytes().await.unwrap())
        .unwrap()
        .to_luma16();
    // A grid point at (x, y) = (2, 2) sits at its measured depth, in millimetres.
    let mm = f32::from(img.get_pixel(2, 2).0[0]);
    assert!((mm - scene_depth(2, 2, W, H) * 1000.0).abs() <= 1.0, "{mm}");
    s.stop().await;
}

#[tokio::test]
async fn json_points_and_evaluate_score_the_metric_map() {
    let s = Server::start(&[]).await;
    let json: Vec<serde_json::Value> = grid_csv()
        .lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|f| f.parse().unwrap()).collect();
            serde_json::json!({"row": v[0], "column": v[1], "depth": v[2]})
        })
        .collect();
    let bytes = serde_json::to_vec(&json).unwrap();
    // Sniffed as JSON even when labelled as plain octets.
    let res = s
        .client
        .post(s.url("/depth"))
        .query(&[("points_frame", "48x36"), ("points_method", "global")])
        .multipart(form(Some(("application/octet-stream", bytes.clone()))))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    assert_eq!(header(&res, "x-points-used"), "80");

    let gt: Vec<f32> = (0..H)
        .flat_map(|y| (0..W).map(move |x| scene_depth(x, y, W, H)))
        .collect();
    let eval_form = || {
        form(Some(("application/json", bytes.clone()))).part(
            "ground_truth",
            Part::bytes(npy_f32(W, H, &gt)).file_name("gt.npy"),
        )
    };
    let res = s
        .client
        .post(s.url("/evaluate"))
        .query(&[("points_frame", "48x36")])
        .multipart(eval_form())
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    let body: serde_json::Value = res.json().await.unwrap();
    assert_eq!(body["pred_convention"], "metric", "{body}");
    assert_eq!(body["alignment"]["method"], "none", "{body}");
    assert_eq!(body["points"]["used"], 80, "{body}");
    assert_eq!(body["points"]["method"], "robust", "{body}");
    assert!(body["abs_rel"].as_f64().unwrap() < 0.08, "{body}");
    s.stop().await;
}

/// What is wrong, the query, the body, the expected status and a word of the detail.
type Case = (
    &'static str,
    Vec<(&'static str, &'static str)>,
    Form,
    u16,
    &'static str,
);

#[tokio::test]
async fn malformed_points_are_problems_and_the_server_keeps_serving() {
    let s = Server::start(&[]).await;
    let post = |query: Vec<(&'static str, &'static str)>, f: Form| {
        s.client
            .post(s.url("/depth"))
            .query(&query)
            .multipart(f)
            .send()
    };
    let csv = |text: &str| form(Some(("text/csv", text.as_bytes().to_vec())));

    let cases: Vec<Case> = vec![
        ("empty file", vec![], csv(""), 400, "empty"),
        (
            "wrong header",
            vec![],
            csv("x,y,z\n1,2,3\n"),
            400,
            "row,column,depth",
        ),
        (
            "no header",
            vec![],
            csv("1,2,3\n4,5,6\n"),
            400,
            "row,column,depth",
        ),
        (
            "not a number",
            vec![],
            csv("row,column,depth\n1,2,abc\n"),
            400,
            "line 2",
        ),
        ("bad json", vec![], csv("[{\"row\": 1}"), 400, "JSON"),
        (
            "json unknown key",
            vec![],
            csv("[{\"row\": 1, \"colum\": 2, \"depth\": 3}]"),
            400,
            "colum",
        ),
        (
            "NaN everywhere",
            vec![],
            csv("row,column,depth\n1,2,nan\n3,4,NaN\n5,6,inf\n"),
            422,
            "got 0 of 3",
        ),
        (
            "all outside the frame",
            vec![("points_frame", "10x10")],
            csv("row,column,depth\n20,2,1\n2,20,1\n-1,2,1\n"),
            422,
            "3 outside",
        ),
        (
            "too few for robust",
            vec![],
            csv("row,column,depth\n1,2,1.5\n3,4,2\n"),
            422,
            "at least 3",
        ),
        (
            "bad frame",
            vec![("points_frame", "10")],
            csv(&grid_csv()),
            400,
            "points_frame",
        ),
        (
            "unknown method",
            vec![("points_method", "magic")],
            csv(&grid_csv()),
            400,
            "points_method",
        ),
        (
            "points without image",
            vec![],
            Form::new().part("points", Part::bytes(grid_csv().into_bytes())),
            400,
            "no 'image'",
        ),
        (
            "method without points",
            vec![("points_method", "robust")],
            form(None),
            400,
            "'points' part",
        ),
    ];
    for (what, query, f, status, needle) in cases {
        let res = post(query, f).await.unwrap();
        let body = problem(res, status).await;
        let detail = body["detail"].as_str().unwrap();
        assert!(detail.contains(needle), "{what}: {detail}");
    }
    let res = s
        .client
        .post(s.url("/evaluate"))
        .multipart(
            Form::new()
                .part("points", Part::bytes(grid_csv().into_bytes()))
                .part("ground_truth", Part::bytes(npy_f32(2, 2, &[1.0; 4]))),
        )
        .send()
        .await
        .unwrap();
    problem(res, 400).await;

    // A valid request still succeeds afterwards.
    let res = post(vec![("points_frame", "48x36")], csv(&grid_csv()))
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    assert_eq!(header(&res, "x-depth-convention"), "metric");
    s.stop().await;
}
