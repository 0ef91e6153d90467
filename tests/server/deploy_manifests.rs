//! The deployment files (docker/, k8s/) checked against the binary itself: every
//! `AQUADEPTH_*` name they use is a variable `aquadepth serve` reads and every value they set
//! parses with its flag; every probe, health-check and scrape path is a real route; and the
//! numbers that must agree across files do (ports, the image's user, shutdown grace periods,
//! the pool size taken from the CPU limit, selectors and names).
//!
//! Schema and lint checks of the same files are scripts/check-deploy.sh (Python tools); this
//! file needs nothing but cargo.

use clap::CommandFactory;
use serde::Deserialize;
use serde_norway::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

// ---------------------------------------------------------------------------------------------
// What the binary accepts.

/// `(method, path)` of every route, from the HTTP layer itself.
fn routes() -> &'static [(&'static str, &'static str)] {
    aquadepth::http::ROUTES
}

fn is_get_route(path: &str) -> bool {
    routes()
        .iter()
        .any(|(method, p)| method.eq_ignore_ascii_case("GET") && *p == path)
}

/// One `aquadepth serve` argument that has an environment variable.
struct ServeVar {
    long: String,
    default: Option<String>,
}

/// `AQUADEPTH_*` variable → its flag, derived from clap (the single source of truth).
fn serve_vars() -> BTreeMap<String, ServeVar> {
    let cli = aquadepth::cli::Cli::command();
    let serve = cli
        .find_subcommand("serve")
        .expect("the CLI has a `serve` subcommand");
    let mut vars = BTreeMap::new();
    for arg in serve.get_arguments() {
        let Some(env) = arg.get_env() else { continue };
        let long = arg
            .get_long()
            .unwrap_or_else(|| panic!("{env:?} has no long flag"));
        let default = arg
            .get_default_values()
            .first()
            .map(|v| v.to_string_lossy().into_owned());
        vars.insert(
            env.to_string_lossy().into_owned(),
            ServeVar {
                long: long.to_owned(),
                default,
            },
        );
    }
    assert!(
        vars.contains_key("AQUADEPTH_ADDR") && vars.len() >= 10,
        "clap introspection found too few variables: {:?}",
        vars.keys().collect::<Vec<_>>()
    );
    vars
}

/// Parse `aquadepth serve --<flag> <value>`, as the binary would for `NAME=value`.
fn parse_setting(vars: &BTreeMap<String, ServeVar>, name: &str, value: &str) -> Result<(), String> {
    let var = vars
        .get(name)
        .ok_or_else(|| format!("{name} is not a serve variable"))?;
    let flag = format!("--{}", var.long);
    <aquadepth::cli::Cli as clap::Parser>::try_parse_from(["aquadepth", "serve", &flag, value])
        .map(|_| ())
        .map_err(|e| e.to_string())
}

// ---------------------------------------------------------------------------------------------
// Reading the deployment files.

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn read(rel: &str) -> String {
    let path = repo().join(rel);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()))
}

/// Every file under docker/ and k8s/, as paths relative to the repository.
fn deploy_files() -> Vec<String> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(&path, out);
            } else {
                out.push(path);
            }
        }
    }
    let mut files = Vec::new();
    for dir in ["docker", "k8s"] {
        walk(&repo().join(dir), &mut files);
    }
    let mut rel: Vec<String> = files
        .iter()
        .map(|p| {
            p.strip_prefix(repo())
                .unwrap()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    rel.sort();
    rel
}

/// All YAML documents of a file.
fn yaml_docs(rel: &str) -> Vec<Value> {
    let text = read(rel);
    serde_norway::Deserializer::from_str(&text)
        .map(|doc| Value::deserialize(doc).unwrap_or_else(|e| panic!("{rel}: {e}")))
        .filter(|v| !v.is_null())
        .collect()
}

/// The one document of `kind` in a file.
fn manifest(rel: &str, kind: &str) -> Value {
    let mut docs: Vec<Value> = yaml_docs(rel)
        .into_iter()
        .filter(|d| d["kind"].as_str() == Some(kind))
        .collect();
    assert_eq!(docs.len(), 1, "{rel}: expected one {kind}");
    docs.remove(0)
}

fn str_at<'a>(v: &'a Value, what: &str) -> &'a str {
    v.as_str()
        .unwrap_or_else(|| panic!("{what}: expected a string, found {v:?}"))
}

fn u64_at(v: &Value, what: &str) -> u64 {
    v.as_u64()
        .unwrap_or_else(|| panic!("{what}: expected an integer, found {v:?}"))
}

/// `AQUADEPTH_<UPPER/DIGITS/_>` names in a text (a bare `AQUADEPTH_*` wildcard is not a name).
fn aquadepth_names(text: &str) -> BTreeSet<String> {
    const PREFIX: &str = "AQUADEPTH_";
    let bytes = text.as_bytes();
    let mut names = BTreeSet::new();
    let mut from = 0;
    while let Some(at) = text[from..].find(PREFIX) {
        let start = from + at;
        let mut end = start + PREFIX.len();
        while end < bytes.len()
            && (bytes[end].is_ascii_uppercase()
                || bytes[end].is_ascii_digit()
                || bytes[end] == b'_')
        {
            end += 1;
        }
        let preceded_by_ident =
            start > 0 && (bytes[start - 1].is_ascii_alphanumeric() || bytes[start - 1] == b'_');
        let name = text[start..end].trim_end_matches('_');
        if !preceded_by_ident && name.len() > PREFIX.len() {
            names.insert(name.to_owned());
        }
        from = end;
    }
    names
}

/// The Dockerfile's final (runtime) stage, instructions with continuation lines joined.
struct Dockerfile {
    /// `(INSTRUCTION, rest)` of the last stage.
    runtime: Vec<(String, String)>,
}

impl Dockerfile {
    fn load() -> Self {
        let text = read("docker/Dockerfile");
        let mut logical = Vec::new();
        let mut current = String::new();
        for line in text.lines() {
            let trimmed = line.trim();
            if current.is_empty() && (trimmed.starts_with('#') || trimmed.is_empty()) {
                continue;
            }
            if trimmed.starts_with('#') {
                continue; // a comment inside a continued instruction
            }
            match trimmed.strip_suffix('\\') {
                Some(head) => {
                    current.push_str(head);
                    current.push(' ');
                }
                None => {
                    current.push_str(trimmed);
                    logical.push(std::mem::take(&mut current));
                }
            }
        }
        let mut stages: Vec<Vec<(String, String)>> = Vec::new();
        for instr in logical {
            let (word, rest) = instr
                .split_once(char::is_whitespace)
                .unwrap_or((&instr, ""));
            let word = word.to_ascii_uppercase();
            if word == "FROM" {
                stages.push(Vec::new());
            }
            if let Some(stage) = stages.last_mut() {
                stage.push((word, rest.trim().to_owned()));
            }
        }
        assert!(
            stages.len() >= 3,
            "docker/Dockerfile: expected a multi-stage build"
        );
        Dockerfile {
            runtime: stages.pop().unwrap(),
        }
    }

    fn all(&self, instruction: &str) -> Vec<&str> {
        self.runtime
            .iter()
            .filter(|(w, _)| w == instruction)
            .map(|(_, rest)| rest.as_str())
            .collect()
    }

    fn one(&self, instruction: &str) -> &str {
        let found = self.all(instruction);
        assert_eq!(found.len(), 1, "runtime stage: expected one {instruction}");
        found[0]
    }

    /// `ENV K=V ...` settings of the runtime stage (values here have no spaces or quotes),
    /// with `${ARG}` references replaced by the stage's `ARG` defaults.
    fn env(&self) -> BTreeMap<String, String> {
        let args: BTreeMap<String, String> = self
            .all("ARG")
            .into_iter()
            .filter_map(|a| a.split_once('='))
            .map(|(k, v)| (k.trim().to_owned(), v.trim().to_owned()))
            .collect();
        let mut env = BTreeMap::new();
        for rest in self.all("ENV") {
            for pair in rest.split_whitespace() {
                let (k, v) = pair
                    .split_once('=')
                    .unwrap_or_else(|| panic!("ENV {rest}: use the KEY=VALUE form"));
                let mut v = v.trim_matches('"').to_owned();
                for (name, default) in &args {
                    v = v.replace(&format!("${{{name}}}"), default);
                }
                assert!(!v.contains("${"), "ENV {k}={v}: an ARG without a default");
                env.insert(k.to_owned(), v);
            }
        }
        env
    }

    /// The URL the exec-form HEALTHCHECK requests.
    fn healthcheck_url(&self) -> String {
        let rest = self.one("HEALTHCHECK");
        let cmd = rest
            .split_once("CMD ")
            .unwrap_or_else(|| panic!("HEALTHCHECK {rest}: no CMD"))
            .1;
        let argv: Vec<String> = serde_json::from_str(cmd)
            .unwrap_or_else(|e| panic!("HEALTHCHECK CMD is not exec form: {e}"));
        let urls: Vec<&String> = argv.iter().filter(|a| a.starts_with("http://")).collect();
        assert_eq!(urls.len(), 1, "HEALTHCHECK: expected one URL in {argv:?}");
        urls[0].clone()
    }
}

/// `http://host:port/path` → (port, path).
fn split_url(url: &str) -> (u16, String) {
    let rest = url
        .strip_prefix("http://")
        .unwrap_or_else(|| panic!("{url}: not http://"));
    let (authority, path) = rest.split_once('/').unwrap_or((rest, ""));
    let port = authority
        .rsplit_once(':')
        .map(|(_, p)| p.parse().unwrap_or_else(|e| panic!("{url}: port: {e}")))
        .unwrap_or(80);
    (port, format!("/{path}"))
}

fn port_of_addr(addr: &str) -> u16 {
    addr.parse::<std::net::SocketAddr>()
        .unwrap_or_else(|e| panic!("{addr}: {e}"))
        .port()
}

/// A Compose duration such as `35s` or `1m`, in seconds.
fn compose_seconds(d: &str) -> u64 {
    if let Some(s) = d.strip_suffix("ms") {
        return s.parse::<u64>().unwrap() / 1000;
    }
    if let Some(s) = d.strip_suffix('s') {
        return s.parse().unwrap_or_else(|e| panic!("{d}: {e}"));
    }
    if let Some(m) = d.strip_suffix('m') {
        return 60 * m.parse::<u64>().unwrap_or_else(|e| panic!("{d}: {e}"));
    }
    panic!("{d}: unsupported duration (use Ns or Nm)")
}

/// The Kubernetes manifests of k8s/: YAML files with an apiVersion, other than kustomizations.
fn k8s_manifest_files() -> Vec<String> {
    deploy_files()
        .into_iter()
        .filter(|f| f.starts_with("k8s/") && f.ends_with(".yaml"))
        .filter(|f| {
            yaml_docs(f)
                .iter()
                .any(|d| d["apiVersion"].is_string() && d["kind"].as_str() != Some("Kustomization"))
        })
        .collect()
}

fn deployment() -> Value {
    manifest("k8s/deployment.yaml", "Deployment")
}

fn the_container(deploy: &Value) -> &Value {
    let containers = deploy["spec"]["template"]["spec"]["containers"]
        .as_sequence()
        .expect("Deployment has containers");
    assert_eq!(
        containers.len(),
        1,
        "one container per pod: it sizes itself to the pod's CPUs"
    );
    &containers[0]
}

fn configmap_data() -> BTreeMap<String, String> {
    let cm = manifest("k8s/configmap.yaml", "ConfigMap");
    cm["data"]
        .as_mapping()
        .expect("ConfigMap has data")
        .iter()
        .map(|(k, v)| {
            let k = str_at(k, "ConfigMap key").to_owned();
            let v = str_at(v, &k).to_owned();
            (k, v)
        })
        .collect()
}

fn compose_service() -> Value {
    let compose = &yaml_docs("docker/compose.yaml")[0];
    compose["services"]["aquadepth"].clone()
}

fn compose_env() -> BTreeMap<String, String> {
    let env = &compose_service()["environment"];
    env.as_mapping()
        .expect("compose aquadepth.environment is a mapping")
        .iter()
        .map(|(k, v)| {
            (
                str_at(k, "env name").to_owned(),
                str_at(v, "env value").to_owned(),
            )
        })
        .collect()
}

/// `{name: value}` a label selector matches, checked against pod template labels.
fn assert_selects(selector: &Value, labels: &Value, what: &str) {
    let wanted = selector
        .as_mapping()
        .unwrap_or_else(|| panic!("{what}: no matchLabels"));
    assert!(!wanted.is_empty(), "{what}: empty selector");
    for (k, v) in wanted {
        assert_eq!(
            &labels[k], v,
            "{what}: pod template lacks label {k:?}={v:?}"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// The checks.

#[test]
fn every_aquadepth_name_in_deploy_files_is_a_serve_variable() {
    let vars = serve_vars();
    let mut used = BTreeSet::new();
    let mut unknown = Vec::new();
    for file in deploy_files() {
        for name in aquadepth_names(&read(&file)) {
            if !vars.contains_key(&name) {
                unknown.push(format!("{file}: {name}"));
            }
            used.insert(name);
        }
    }
    assert!(
        unknown.is_empty(),
        "names the binary does not read:\n{}",
        unknown.join("\n")
    );
    // The scan must have seen the files' settings, or it checked nothing.
    for expected in [
        "AQUADEPTH_ADDR",
        "AQUADEPTH_LOG_FORMAT",
        "AQUADEPTH_WORKERS",
        "AQUADEPTH_SHUTDOWN_GRACE_S",
    ] {
        assert!(
            used.contains(expected),
            "{expected} not found in docker/ or k8s/"
        );
    }
    // Every setting is documented for container users.
    let docs = aquadepth_names(&read("docker/README.md"));
    let undocumented: Vec<&String> = vars.keys().filter(|v| !docs.contains(*v)).collect();
    assert!(
        undocumented.is_empty(),
        "docker/README.md misses {undocumented:?}"
    );
}

#[test]
fn name_scan_finds_names_and_skips_wildcards() {
    let names =
        aquadepth_names("AQUADEPTH_ADDR=1 `AQUADEPTH_*` XAQUADEPTH_NO $AQUADEPTH_MAX_BATCH_,");
    assert_eq!(
        names.into_iter().collect::<Vec<_>>(),
        ["AQUADEPTH_ADDR", "AQUADEPTH_MAX_BATCH"]
    );
}

#[test]
fn every_value_set_for_a_serve_variable_parses() {
    let vars = serve_vars();
    let deploy = deployment();
    let container_env: Vec<(String, String)> = the_container(&deploy)["env"]
        .as_sequence()
        .expect("container env")
        .iter()
        .filter(|e| e["value"].is_string())
        .map(|e| {
            (
                str_at(&e["name"], "env name").to_owned(),
                str_at(&e["value"], "env value").to_owned(),
            )
        })
        .collect();
    let sources: Vec<(&str, Vec<(String, String)>)> = vec![
        (
            "docker/Dockerfile ENV",
            Dockerfile::load()
                .env()
                .into_iter()
                .filter(|(k, _)| k.starts_with("AQUADEPTH_"))
                .collect(),
        ),
        ("k8s/configmap.yaml", configmap_data().into_iter().collect()),
        ("k8s/deployment.yaml env", container_env),
        (
            "docker/compose.yaml environment",
            compose_env().into_iter().collect(),
        ),
    ];
    let mut checked = 0;
    let mut bad = Vec::new();
    for (source, settings) in &sources {
        for (name, value) in settings {
            if let Err(e) = parse_setting(&vars, name, value) {
                bad.push(format!("{source}: {name}={value}: {e}"));
            }
            checked += 1;
        }
    }
    assert!(
        bad.is_empty(),
        "settings the binary rejects:\n{}",
        bad.join("\n")
    );
    assert!(checked >= 10, "only {checked} settings found");
    // And the check can fail: a wrong value is rejected.
    assert!(parse_setting(&vars, "AQUADEPTH_LOG_FORMAT", "xml").is_err());
    assert!(parse_setting(&vars, "AQUADEPTH_ADDR", "0.0.0.0").is_err());
}

#[test]
fn probe_healthcheck_and_scrape_paths_are_routes() {
    let deploy = deployment();
    let container = the_container(&deploy);
    let probe_path = |probe: &str| -> String {
        str_at(
            &container[probe]["httpGet"]["path"],
            &format!("{probe}.httpGet.path"),
        )
        .to_owned()
    };
    // Warm-up gates the start, readiness gates traffic, liveness only asks "is it running".
    assert_eq!(probe_path("startupProbe"), "/readyz");
    assert_eq!(probe_path("readinessProbe"), "/readyz");
    assert_eq!(probe_path("livenessProbe"), "/healthz");

    let annotations = &deploy["spec"]["template"]["metadata"]["annotations"];
    let scrape_k8s = str_at(&annotations["prometheus.io/path"], "prometheus.io/path").to_owned();

    let prometheus = &yaml_docs("docker/prometheus.yml")[0];
    let jobs = prometheus["scrape_configs"]
        .as_sequence()
        .expect("scrape_configs");
    let aquadepth_job = jobs
        .iter()
        .find(|j| j["job_name"].as_str() == Some("aquadepth"))
        .expect("an aquadepth scrape job");
    let scrape_compose = aquadepth_job["metrics_path"]
        .as_str()
        .unwrap_or("/metrics")
        .to_owned();

    let (_, health) = split_url(&Dockerfile::load().healthcheck_url());
    assert_eq!(
        health, "/healthz",
        "Docker's HEALTHCHECK is a liveness check"
    );

    for (what, path) in [
        ("startupProbe", probe_path("startupProbe")),
        ("readinessProbe", probe_path("readinessProbe")),
        ("livenessProbe", probe_path("livenessProbe")),
        ("prometheus.io/path", scrape_k8s),
        ("prometheus.yml metrics_path", scrape_compose),
        ("HEALTHCHECK", health),
    ] {
        assert!(
            is_get_route(&path),
            "{what}: {path} is not a GET route of the service"
        );
    }
    assert!(
        !is_get_route("/health"),
        "the route check must be able to fail"
    );
}

#[test]
fn ports_agree_across_image_manifests_and_compose() {
    let docker = Dockerfile::load();
    let env = docker.env();
    let port = port_of_addr(&env["AQUADEPTH_ADDR"]);
    assert_eq!(
        docker.one("EXPOSE").trim_end_matches("/tcp"),
        port.to_string(),
        "EXPOSE"
    );
    assert_eq!(
        split_url(&docker.healthcheck_url()).0,
        port,
        "HEALTHCHECK port"
    );

    let cm = configmap_data();
    let k8s_port = cm
        .get("AQUADEPTH_ADDR")
        .map(|a| port_of_addr(a))
        .unwrap_or(port);
    let deploy = deployment();
    let container = the_container(&deploy);
    let ports = container["ports"].as_sequence().expect("container ports");
    let http = ports
        .iter()
        .find(|p| p["name"].as_str() == Some("http"))
        .expect("a container port named http");
    assert_eq!(
        u64_at(&http["containerPort"], "containerPort"),
        u64::from(k8s_port)
    );
    for probe in ["startupProbe", "readinessProbe", "livenessProbe"] {
        let p = &container[probe]["httpGet"]["port"];
        assert!(
            p.as_str() == Some("http") || p.as_u64() == Some(u64::from(k8s_port)),
            "{probe} port {p:?}"
        );
    }
    let annotations = &deploy["spec"]["template"]["metadata"]["annotations"];
    assert_eq!(
        str_at(&annotations["prometheus.io/port"], "prometheus.io/port"),
        k8s_port.to_string()
    );

    let svc = manifest("k8s/service.yaml", "Service");
    for sp in svc["spec"]["ports"].as_sequence().expect("service ports") {
        let target = &sp["targetPort"];
        assert!(
            target.as_str() == Some("http") || target.as_u64() == Some(u64::from(k8s_port)),
            "Service targetPort {target:?} is not the container's port"
        );
    }

    let compose = compose_service();
    let compose_port = compose_env()
        .get("AQUADEPTH_ADDR")
        .map(|a| port_of_addr(a))
        .unwrap_or(port);
    let published: Vec<&str> = compose["ports"]
        .as_sequence()
        .expect("compose ports")
        .iter()
        .map(|p| str_at(p, "compose port"))
        .collect();
    assert!(
        published
            .iter()
            .any(|p| p.rsplit(':').next() == Some(&compose_port.to_string())),
        "compose publishes {published:?}, the service listens on {compose_port}"
    );
    let prometheus = &yaml_docs("docker/prometheus.yml")[0];
    let targets = serde_norway::to_string(&prometheus["scrape_configs"]).unwrap();
    assert!(
        targets.contains(&format!("aquadepth:{compose_port}")),
        "prometheus.yml target port"
    );
}

#[test]
fn pod_runs_as_the_image_user_with_a_locked_down_container() {
    let docker = Dockerfile::load();
    let user = docker.one("USER");
    let (uid, gid) = user.split_once(':').unwrap_or((user, user));
    let uid: u64 = uid
        .parse()
        .expect("USER is numeric, so runAsNonRoot can verify it");
    let gid: u64 = gid.parse().expect("USER's group is numeric");
    assert_ne!(uid, 0, "the image must not run as root");

    let deploy = deployment();
    let pod = &deploy["spec"]["template"]["spec"];
    let container = the_container(&deploy);
    // A container-level setting overrides the pod-level one.
    let effective = |key: &str| -> Value {
        let c = &container["securityContext"][key];
        if c.is_null() {
            pod["securityContext"][key].clone()
        } else {
            c.clone()
        }
    };
    assert_eq!(effective("runAsNonRoot").as_bool(), Some(true));
    assert_eq!(
        effective("runAsUser").as_u64(),
        Some(uid),
        "runAsUser = the image's USER"
    );
    assert_eq!(
        effective("runAsGroup").as_u64(),
        Some(gid),
        "runAsGroup = the image's group"
    );
    assert_eq!(
        effective("seccompProfile")["type"].as_str(),
        Some("RuntimeDefault")
    );
    let sc = &container["securityContext"];
    assert_eq!(sc["readOnlyRootFilesystem"].as_bool(), Some(true));
    assert_eq!(sc["allowPrivilegeEscalation"].as_bool(), Some(false));
    let drop: Vec<&str> = sc["capabilities"]["drop"]
        .as_sequence()
        .expect("capabilities.drop")
        .iter()
        .map(|c| str_at(c, "capability"))
        .collect();
    assert!(drop.contains(&"ALL"), "capabilities.drop = {drop:?}");
    // The only writable path is a mounted volume.
    let mounts: Vec<&str> = container["volumeMounts"]
        .as_sequence()
        .map(|m| {
            m.iter()
                .map(|v| str_at(&v["mountPath"], "mountPath"))
                .collect()
        })
        .unwrap_or_default();
    assert!(
        mounts.contains(&"/tmp"),
        "/tmp must be a volume on a read-only root: {mounts:?}"
    );
    // Service links would put AQUADEPTH_SERVICE_HOST etc. into the binary's namespace.
    assert_eq!(pod["enableServiceLinks"].as_bool(), Some(false));
}

#[test]
fn termination_grace_covers_the_prestop_pause_and_the_drain() {
    let vars = serve_vars();
    let default_grace: u64 = vars["AQUADEPTH_SHUTDOWN_GRACE_S"]
        .default
        .as_deref()
        .expect("a default grace period")
        .parse()
        .unwrap();

    let cm = configmap_data();
    let grace = cm
        .get("AQUADEPTH_SHUTDOWN_GRACE_S")
        .map(|g| g.parse::<u64>().unwrap())
        .unwrap_or(default_grace);
    let deploy = deployment();
    let container = the_container(&deploy);
    let pre_stop = &container["lifecycle"]["preStop"];
    let pause = if pre_stop["sleep"].is_mapping() {
        u64_at(&pre_stop["sleep"]["seconds"], "preStop.sleep.seconds")
    } else {
        let argv = pre_stop["exec"]["command"]
            .as_sequence()
            .expect("a preStop sleep or exec");
        assert_eq!(argv[0].as_str(), Some("sleep"));
        str_at(&argv[1], "sleep seconds").parse().unwrap()
    };
    assert!(
        pause > 0,
        "preStop must pause so that endpoints drain before SIGTERM"
    );
    let tgps = u64_at(
        &deploy["spec"]["template"]["spec"]["terminationGracePeriodSeconds"],
        "terminationGracePeriodSeconds",
    );
    assert!(
        tgps > grace + pause,
        "terminationGracePeriodSeconds {tgps} must exceed grace {grace} + preStop {pause}"
    );

    let compose = compose_service();
    let compose_grace = compose_env()
        .get("AQUADEPTH_SHUTDOWN_GRACE_S")
        .map(|g| g.parse::<u64>().unwrap())
        .unwrap_or(default_grace);
    let stop = compose_seconds(str_at(&compose["stop_grace_period"], "stop_grace_period"));
    assert!(
        stop > compose_grace,
        "compose stop_grace_period {stop}s <= grace {compose_grace}s"
    );
}

#[test]
fn session_pool_is_sized_from_the_cpu_limit() {
    let deploy = deployment();
    let container = the_container(&deploy);
    let name = str_at(&container["name"], "container name");
    let env = container["env"].as_sequence().expect("container env");
    let find = |n: &str| {
        env.iter()
            .find(|e| e["name"].as_str() == Some(n))
            .unwrap_or_else(|| panic!("{n} not set"))
    };
    let field = &find("AQUADEPTH_WORKERS")["valueFrom"]["resourceFieldRef"];
    assert_eq!(field["resource"].as_str(), Some("limits.cpu"));
    assert_eq!(field["containerName"].as_str(), Some(name));
    assert_eq!(field["divisor"].as_str().unwrap_or("1"), "1", "whole CPUs");
    assert_eq!(find("AQUADEPTH_INTRA_THREADS")["value"].as_str(), Some("1"));
    let limits = &container["resources"]["limits"];
    assert!(
        !limits["cpu"].is_null() && !limits["memory"].is_null(),
        "CPU and memory limits"
    );
    assert!(
        !container["resources"]["requests"]["cpu"].is_null(),
        "a CPU request (the HPA's base)"
    );
    // `env` silently overrides `envFrom`: the ConfigMap must not pretend to set these.
    let cm = configmap_data();
    for n in ["AQUADEPTH_WORKERS", "AQUADEPTH_INTRA_THREADS"] {
        assert!(
            !cm.contains_key(n),
            "{n} is set in deployment.yaml, not the ConfigMap"
        );
    }
}

/// Kubernetes quantity in bytes (`2Gi`, `512Mi`, `1G`, plain bytes).
fn quantity_bytes(q: &str) -> u64 {
    let units = [
        ("Ki", 1u64 << 10),
        ("Mi", 1 << 20),
        ("Gi", 1 << 30),
        ("k", 1_000),
        ("M", 1_000_000),
        ("G", 1_000_000_000),
    ];
    for (suffix, mul) in units {
        if let Some(n) = q.strip_suffix(suffix) {
            return n.parse::<u64>().expect("quantity") * mul;
        }
    }
    q.parse().expect("quantity in bytes")
}

#[test]
fn memory_budget_fits_the_pod_memory_limit() {
    let deploy = deployment();
    let container = the_container(&deploy);
    let limit = quantity_bytes(str_at(
        &container["resources"]["limits"]["memory"],
        "memory limit",
    ));
    let cm = configmap_data();
    let budget: u64 = cm["AQUADEPTH_MAX_QUEUED_BYTES"].parse().unwrap();
    let body: u64 = cm["AQUADEPTH_MAX_BODY_BYTES"].parse().unwrap();
    // Bodies may take at most half the pod's memory: the rest is for decoded frames and
    // working buffers of the running jobs, and the process itself.
    assert!(
        budget * 2 <= limit,
        "budget {budget} B is over half the {limit} B memory limit"
    );
    assert!(budget >= body, "the budget holds at least one largest body");
}

#[test]
fn manifests_are_wired_together() {
    let deploy = deployment();
    let name = str_at(&deploy["metadata"]["name"], "Deployment name").to_owned();
    let template_labels = &deploy["spec"]["template"]["metadata"]["labels"];
    assert!(
        deploy["spec"]["replicas"].is_null(),
        "the HPA owns replicas"
    );
    assert_selects(
        &deploy["spec"]["selector"]["matchLabels"],
        template_labels,
        "Deployment",
    );

    let svc = manifest("k8s/service.yaml", "Service");
    assert_selects(&svc["spec"]["selector"], template_labels, "Service");
    let pdb = manifest("k8s/pdb.yaml", "PodDisruptionBudget");
    assert_selects(
        &pdb["spec"]["selector"]["matchLabels"],
        template_labels,
        "PodDisruptionBudget",
    );

    let cm = manifest("k8s/configmap.yaml", "ConfigMap");
    let container = the_container(&deploy);
    let env_from: Vec<&str> = container["envFrom"]
        .as_sequence()
        .expect("envFrom")
        .iter()
        .filter_map(|e| e["configMapRef"]["name"].as_str())
        .collect();
    assert!(
        env_from.contains(&str_at(&cm["metadata"]["name"], "ConfigMap name")),
        "envFrom the ConfigMap"
    );

    // Both autoscaler variants drive this Deployment and share a name, so that switching
    // replaces the HPA instead of adding a second one to fight over the replica count.
    let hpa = manifest("k8s/hpa.yaml", "HorizontalPodAutoscaler");
    let hpa_q = manifest("k8s/hpa-queue-depth.yaml", "HorizontalPodAutoscaler");
    for h in [&hpa, &hpa_q] {
        let target = &h["spec"]["scaleTargetRef"];
        assert_eq!(target["kind"].as_str(), Some("Deployment"));
        assert_eq!(target["name"].as_str(), Some(name.as_str()));
    }
    assert_eq!(hpa["metadata"]["name"], hpa_q["metadata"]["name"]);
    let metric_names: Vec<&str> = hpa_q["spec"]["metrics"]
        .as_sequence()
        .expect("metrics")
        .iter()
        .filter_map(|m| m["pods"]["metric"]["name"].as_str())
        .collect();
    assert_eq!(metric_names, ["aquadepth_queue_depth"]);
    let adapter = read("k8s/prometheus-adapter-values.yaml");
    assert!(
        adapter.contains("as: \"aquadepth_queue_depth\""),
        "the adapter serves the HPA's metric"
    );

    // The default kustomization lists every manifest but the queue-depth variant.
    let kustomization = &yaml_docs("k8s/kustomization.yaml")[0];
    let listed: BTreeSet<String> = kustomization["resources"]
        .as_sequence()
        .expect("resources")
        .iter()
        .map(|r| format!("k8s/{}", str_at(r, "resource")))
        .collect();
    // k8s/gpu/ is a component (its own kustomization, patches of these manifests).
    let expected: BTreeSet<String> = k8s_manifest_files()
        .into_iter()
        .filter(|f| f != "k8s/hpa-queue-depth.yaml" && !f.starts_with("k8s/gpu/"))
        .collect();
    assert_eq!(listed, expected, "k8s/kustomization.yaml resources");
    assert_eq!(
        expected.len(),
        5,
        "configmap, deployment, service, hpa, pdb: {expected:?}"
    );
}

#[test]
fn image_carries_onnx_runtime_models_and_container_defaults() {
    let docker = Dockerfile::load();
    let env = docker.env();
    assert_eq!(
        env.get("AQUADEPTH_ADDR").map(String::as_str),
        Some("0.0.0.0:8080")
    );
    assert_eq!(
        env.get("AQUADEPTH_LOG_FORMAT").map(String::as_str),
        Some("json")
    );
    // ORT_DYLIB_PATH names a file in the folder the ort stage's libraries are copied to.
    let dylib = Path::new(&env["ORT_DYLIB_PATH"]);
    let lib_dir = dylib.parent().unwrap().to_string_lossy().into_owned();
    assert!(
        docker
            .all("COPY")
            .iter()
            .any(|c| c.starts_with("--from=ort ") && c.trim_end_matches('/').ends_with(&lib_dir)),
        "no COPY --from=ort into {lib_dir}"
    );
    assert!(
        dylib
            .file_name()
            .unwrap()
            .to_string_lossy()
            .starts_with("libonnxruntime.so")
    );
    assert!(
        docker.all("VOLUME").iter().any(|v| v.contains("/models")),
        "VOLUME /models"
    );
    assert!(
        docker
            .all("COPY")
            .iter()
            .any(|c| c.starts_with("--from=builder ")
                && c.trim_end_matches('/').ends_with("/models")),
        "the repository's models/ are copied to /models"
    );

    // The ORT stage downloads exactly the pinned wheel, verified by hash.
    let req = read("docker/onnxruntime-requirements.txt");
    assert!(req.contains("onnxruntime==1.31.1"), "onnxruntime pin");
    assert!(
        req.matches("--hash=sha256:").count() >= 2,
        "wheel hashes for x86_64 and aarch64"
    );
    let dockerfile = read("docker/Dockerfile");
    assert!(
        dockerfile.contains("--require-hashes"),
        "pip download must check the hashes"
    );

    // The build context keeps what the build reads.
    let ignore = read(".dockerignore");
    let excluded: Vec<&str> = ignore
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#') && !l.starts_with('!'))
        .collect();
    for needed in ["src", "Cargo.toml", "Cargo.lock", "benches", "models"] {
        assert!(
            !excluded
                .iter()
                .any(|e| e.trim_start_matches('/') == needed || *e == "*"),
            ".dockerignore excludes {needed}, which the build needs"
        );
    }
    // The ort stage copies ORT_REQUIREMENTS from the context: the Dockerfile's default and
    // every value the GPU build passes (compose, check-image) must get through the ignore file.
    let mut requirements: Vec<String> = Vec::new();
    for file in [
        "docker/Dockerfile",
        "docker/compose.yaml",
        "scripts/check-image.sh",
    ] {
        for line in read(file).lines() {
            let Some(at) = line.find("ORT_REQUIREMENTS") else {
                continue;
            };
            let value = line[at + "ORT_REQUIREMENTS".len()..]
                .trim_start_matches([':', '=', ' '])
                .split([' ', '"', '\''])
                .next()
                .unwrap_or("");
            if value.starts_with("docker/") && !requirements.iter().any(|r| r == value) {
                requirements.push(value.to_owned());
            }
        }
    }
    assert!(
        requirements
            .iter()
            .any(|r| r == "docker/onnxruntime-gpu-requirements.txt")
            && requirements
                .iter()
                .any(|r| r == "docker/onnxruntime-requirements.txt"),
        "{requirements:?}"
    );
    for r in &requirements {
        assert!(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join(r)
                .is_file(),
            "{r} exists"
        );
        assert!(
            ignore.lines().any(|l| l.trim() == format!("!{r}")),
            ".dockerignore lets {r} through: the ort stage copies it"
        );
    }
}

#[test]
fn image_tags_follow_the_crate_version() {
    let version = env!("CARGO_PKG_VERSION");
    let expected = format!("aquadepth:{version}");
    let deploy = deployment();
    assert_eq!(
        str_at(&the_container(&deploy)["image"], "image"),
        expected,
        "deployment.yaml"
    );
    assert_eq!(
        str_at(&compose_service()["image"], "compose image"),
        expected,
        "compose.yaml"
    );
    let kustomization = &yaml_docs("k8s/kustomization.yaml")[0];
    let images = kustomization["images"]
        .as_sequence()
        .expect("kustomization images");
    let ours = images
        .iter()
        .find(|i| i["name"].as_str() == Some("aquadepth"))
        .expect("an images entry for aquadepth");
    assert_eq!(
        str_at(&ours["newTag"], "newTag"),
        version,
        "kustomization.yaml newTag"
    );
    for doc in ["docker/README.md", "k8s/README.md"] {
        assert!(
            read(doc).contains(&expected),
            "{doc} builds or runs {expected}"
        );
    }
}
