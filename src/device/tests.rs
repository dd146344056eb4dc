use super::*;

fn env(set: &'static [(&'static str, &'static str)]) -> impl Fn(&str) -> Option<String> {
    move |name| {
        set.iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| v.to_string())
    }
}

#[test]
fn the_local_rank_comes_from_the_first_launcher_variable_set() {
    assert_eq!(local_rank(env(&[])).expect("none set"), None);
    assert_eq!(
        local_rank(env(&[("OMPI_COMM_WORLD_LOCAL_RANK", "3")])).expect("Open MPI"),
        Some(3)
    );
    assert_eq!(
        local_rank(env(&[("MPI_LOCALRANKID", " 1\n")])).expect("MPICH"),
        Some(1)
    );
    assert_eq!(
        local_rank(env(&[("SLURM_LOCALID", "2")])).expect("Slurm"),
        Some(2)
    );
    // mpirun inside a Slurm allocation: the MPI launcher's own variable wins over Slurm's.
    assert_eq!(
        local_rank(env(&[
            ("SLURM_LOCALID", "0"),
            ("OMPI_COMM_WORLD_LOCAL_RANK", "5")
        ]))
        .expect("both"),
        Some(5)
    );
    for bad in ["-1", "x", ""] {
        let e = local_rank(|n: &str| (n == "SLURM_LOCALID").then(|| bad.to_string()))
            .expect_err("not a rank");
        assert!(e.to_string().contains("SLURM_LOCALID"), "{e}");
    }
}

#[test]
fn cpu_devices_are_the_same_for_every_local_rank() {
    for rank in [0, 1, 7] {
        assert!(device_for_local_rank("ndarray", rank).is_ok());
    }
    assert!(matches!(
        device_for_local_rank("nonsense", 1),
        Err(Error::UnknownDevice { .. })
    ));
}
