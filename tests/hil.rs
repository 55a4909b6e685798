//! The hardware-in-the-loop fault matrix's process-level rows, run as CI
//! runs them: the release binary against the simulated SDH firmware on a
//! pseudo-terminal, judged from the hand's side (`handover hil`). The table
//! is printed and written to target/hil-matrix.txt.

mod common;

#[test]
fn every_row_of_the_fault_matrix_passes() {
    let out = common::handover(&["hil", "--normal-s", "12", "--fault-s", "6"]);
    let stdout = common::text(&out.stdout);
    println!("{stdout}");
    let _ = std::fs::write(common::root().join("target/hil-matrix.txt"), &stdout);
    assert!(out.status.success(), "{stdout}\n{}", common::text(&out.stderr));
    // 26 rows (8 against the Kortex base emulator, two torque-calibration
    // rows); the CAN row is skipped, saying why, where there is no AF_CAN or
    // vcan0.
    let summary = stdout.lines().find(|l| l.starts_with("fault matrix:")).unwrap_or_default();
    assert!(
        summary == "fault matrix: 26/26 rows pass" || summary == "fault matrix: 25/25 rows pass, 1 skipped",
        "{stdout}"
    );
    assert!(!stdout.contains("[FAIL]"), "{stdout}");
    for row in [
        "torque-calibration: Kortex arm's torque sign reversed",
        "torque-calibration: corrupt torque offsets",
    ] {
        assert!(stdout.contains(&format!("[pass] {row}")), "no passing row {row:?}:\n{stdout}");
    }
    if let Some(line) = stdout.lines().find(|l| l.trim_start().starts_with("skipped:")) {
        eprintln!("{}", line.trim());
    }
}
