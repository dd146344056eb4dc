use super::*;

#[test]
fn the_estimates_stay_below_the_measured_peaks() {
    // docs/performance.md: 72 MB for the corridor's step, 1.40 GB for the swarm's.
    let c = RunConfig::default_corridor();
    let corridor = training_bytes(&c, 4).unwrap();
    assert!(corridor < 72_000_000, "corridor: {}", human(corridor));
    let mut swarm = c.clone();
    swarm.model.width = 512;
    swarm.train.nt = 26;
    let swarm = training_bytes(&swarm, 150).unwrap();
    assert!(swarm < 1_400_000_000, "swarm: {}", human(swarm));
    assert!(swarm > 700_000_000, "swarm: {}", human(swarm));
}

#[test]
fn the_shipped_configs_fit_and_absurd_sizes_do_not() {
    let c = RunConfig::default_corridor();
    let mut wide = c.clone();
    wide.model.width = 100_000_000;
    assert!(training_bytes(&wide, 4).unwrap() > SANE_CAP);
    wide.model.width = usize::MAX;
    assert_eq!(training_bytes(&wide, 4), None);
    let err = check_training(&wide, 4, "x.toml").unwrap_err().to_string();
    assert!(
        err.contains("model.width") && err.contains("overflows"),
        "{err}"
    );
    let mut many = c.clone();
    many.train.n_train = 10_000_000_000;
    let err = check_training(&many, 4, "x.toml").unwrap_err().to_string();
    assert!(err.contains("train.n_train"), "{err}");
}

#[test]
fn meminfo_is_read_in_bytes() {
    let text = "MemTotal:       16000000 kB\nMemAvailable:    1000 kB\n";
    assert_eq!(parse_meminfo(text), Some(1_024_000));
    assert_eq!(parse_meminfo("MemTotal: 3 kB\n"), None);
    assert_eq!(human(3 << 30), "3.0 GiB");
    assert_eq!(human(512), "512.0 B");
}
