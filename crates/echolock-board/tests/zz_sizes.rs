#[test]
fn sizes() {
    use core::mem::size_of;
    println!(
        "Board<512> {}",
        size_of::<echolock_board::app::Board<512>>()
    );
    println!(
        "SpinRotator {}",
        size_of::<echolock_core::spin_rotator::SpinRotator>()
    );
    println!(
        "SpinRotatorState {}",
        size_of::<echolock_core::spin_rotator::SpinRotatorState>()
    );
    println!(
        "Tracker state {}",
        size_of::<echolock_core::amplitude_tracker::AmplitudeTrackerState>()
    );
    println!(
        "PeriodFit {}",
        size_of::<echolock_core::amplitude_estimate::PeriodFit>()
    );
    println!("Harmonics {}", size_of::<echolock_core::Harmonics>());
}
