//! The container files, checked without a Docker engine: the Dockerfile builds through
//! `scripts/build_release.sh`, runs as a non-root user with a health check, and every
//! configuration in `config/` loads through the real loader, also with the image's
//! environment applied.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn read(path: &str) -> String {
    std::fs::read_to_string(root().join(path)).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// The Dockerfile's instructions, continuation lines joined and comments dropped:
/// `(INSTRUCTION, arguments)`.
fn instructions(dockerfile: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut current = String::new();
    for line in dockerfile.lines() {
        let trimmed = line.trim();
        if trimmed.starts_with('#') || (trimmed.is_empty() && current.is_empty()) {
            continue;
        }
        match trimmed.strip_suffix('\\') {
            Some(part) => {
                current.push_str(part);
                current.push(' ');
            }
            None => {
                current.push_str(trimmed);
                let (keyword, rest) = current.split_once(' ').unwrap_or((&current, ""));
                out.push((keyword.to_ascii_uppercase(), rest.trim().to_owned()));
                current.clear();
            }
        }
    }
    out
}

/// `ENV` of the final stage as a map (`KEY=value` pairs).
fn runtime_env(instructions: &[(String, String)]) -> HashMap<String, String> {
    let last_from = instructions.iter().rposition(|(k, _)| k == "FROM").unwrap();
    instructions[last_from..]
        .iter()
        .filter(|(k, _)| k == "ENV")
        .flat_map(|(_, v)| v.split_whitespace().map(str::to_owned).collect::<Vec<_>>())
        .filter_map(|pair| {
            pair.split_once('=')
                .map(|(k, v)| (k.to_owned(), v.trim_matches('"').to_owned()))
        })
        .collect()
}

#[test]
fn the_dockerfile_builds_with_the_script_and_runs_unprivileged_with_a_health_check() {
    let dockerfile = read("Dockerfile");
    let steps = instructions(&dockerfile);
    let froms: Vec<&str> = steps
        .iter()
        .filter(|(k, _)| k == "FROM")
        .map(|(_, v)| v.as_str())
        .collect();
    assert_eq!(froms.len(), 2, "multi-stage: {froms:?}");
    assert!(froms[0].starts_with("rust:1-bookworm"), "{froms:?}");
    assert!(froms[1].starts_with("debian:bookworm-slim"), "{froms:?}");
    let last_from = steps.iter().rposition(|(k, _)| k == "FROM").unwrap();
    let (builder, runtime) = steps.split_at(last_from);

    // The build is the script, and the script builds the release binary.
    assert!(
        builder
            .iter()
            .any(|(k, v)| k == "RUN" && v.contains("./scripts/build_release.sh")),
        "the builder stage must RUN scripts/build_release.sh: {builder:?}"
    );
    let script = read("scripts/build_release.sh");
    assert!(
        script.contains("cargo build --release --locked"),
        "{script}"
    );
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        let mode = std::fs::metadata(root().join("scripts/build_release.sh"))
            .unwrap()
            .permissions()
            .mode();
        assert!(
            mode & 0o111 != 0,
            "scripts/build_release.sh is not executable"
        );
    }
    // What the runtime stage copies from the builder is what the script installs.
    assert!(
        runtime
            .iter()
            .any(|(k, v)| k == "COPY" && v.contains("--from=builder /out/alfe")),
        "{runtime:?}"
    );

    let user = runtime
        .iter()
        .rev()
        .find(|(k, _)| k == "USER")
        .map(|(_, v)| v.clone())
        .expect("the runtime stage sets USER");
    let name = user.split(':').next().unwrap();
    assert!(
        !name.is_empty() && name != "root" && name != "0",
        "the runtime user must not be root: USER {user}"
    );
    let health = runtime
        .iter()
        .find(|(k, _)| k == "HEALTHCHECK")
        .map(|(_, v)| v.clone())
        .expect("a HEALTHCHECK");
    assert!(
        health.contains("CMD") && health.contains("alfe") && health.contains("healthcheck"),
        "{health}"
    );
    assert!(runtime.iter().any(|(k, v)| k == "EXPOSE" && v == "8080"));
    assert!(
        runtime
            .iter()
            .any(|(k, v)| k == "VOLUME" && v.contains("/data"))
    );
    let env = runtime_env(&steps);
    assert_eq!(env["ALFE_LISTEN"], "0.0.0.0:8080");
    assert!(env["ALFE_DATABASE_URL"].starts_with("sqlite:///data/"));
    assert!(
        !env.contains_key("ALFE_ADMIN_TOKEN"),
        "no token is baked into the image"
    );
    // The health check's URL follows ALFE_LISTEN.
    assert_eq!(
        alfe::cli::local_url(Some(&env["ALFE_LISTEN"])),
        "http://127.0.0.1:8080"
    );

    let ignore = read(".dockerignore");
    assert!(ignore.lines().any(|l| l.trim() == "target/"), "{ignore}");
}

#[test]
fn compose_waits_for_a_healthy_postgres() {
    let compose = read("docker-compose.yml");
    for needle in [
        "image: postgres:",
        "healthcheck:",
        "pg_isready",
        "condition: service_healthy",
        "ALFE_DATABASE_URL: postgres://",
        "ALFE_ADMIN_TOKEN",
        "/etc/alfe/postgres.example.toml",
    ] {
        assert!(
            compose.contains(needle),
            "docker-compose.yml lacks {needle:?}"
        );
    }
}

fn config_files() -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(root().join("config"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    files
}

#[test]
fn every_config_file_loads_through_the_real_loader() {
    let files = config_files();
    let names: Vec<String> = files
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    for expected in ["gf5b.toml", "docker.toml", "postgres.example.toml"] {
        assert!(names.iter().any(|n| n == expected), "{names:?}");
    }
    let env = runtime_env(&instructions(&read("Dockerfile")));
    for path in &files {
        let plain = alfe::cli::load_config(Some(path), |_| None)
            .unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
        // As the image runs it: the Dockerfile's ENV and a token from `docker run -e`.
        let contained = alfe::cli::load_config(Some(path), |key| match key {
            "ALFE_ADMIN_TOKEN" => Some("from-the-environment".to_owned()),
            other => env.get(other).cloned(),
        })
        .unwrap_or_else(|e| panic!("{} with the image's environment: {e:#}", path.display()));
        assert_eq!(contained.auth.admin_token, "from-the-environment");
        assert_eq!(contained.server.listen, "0.0.0.0:8080");
        assert_eq!(
            plain.satellite,
            alfe::config::Config::shipped().satellite,
            "{}: the example configs carry the shipped satellite profile",
            path.display()
        );
    }
    let docker =
        alfe::cli::load_config(Some(&root().join("config/docker.toml")), |_| None).unwrap();
    assert_eq!(docker.database.url, "sqlite:///data/alfe.db?mode=rwc");
    assert_eq!(docker.server.listen, "0.0.0.0:8080");
    let postgres =
        alfe::cli::load_config(Some(&root().join("config/postgres.example.toml")), |_| None)
            .unwrap();
    assert!(postgres.database.url.starts_with("postgres://"));
    // A file that does not parse is refused with its name.
    let bad = std::env::temp_dir().join(format!("alfe-bad-{}.toml", std::process::id()));
    std::fs::write(&bad, "[satellite]\ninclination_deg = 400.0\n").unwrap();
    let error = alfe::cli::load_config(Some(Path::new(&bad)), |_| None).unwrap_err();
    assert!(
        format!("{error:#}").contains(&bad.display().to_string()),
        "{error:#}"
    );
    let _ = std::fs::remove_file(bad);
}
