//! Sensor fault injection for the simulated and scripted sources
//! (`handover run --inject KIND@AT+FOR`), so that the fault matrix can
//! break the arm's and the camera's streams inside the very binary that
//! is deployed. Times are the controller's clock (the seconds its output
//! lines print). Torque faults wrap any torque source; camera faults need
//! the simulator's camera, which applies them to its frames before the
//! vision stage sees them. Never available for a hardware source.

use std::str::FromStr;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use crate::domain::{TorqueSample, JOINTS};
use crate::sources::{TorqueItem, TorqueSource};
use crate::time::Timestamp;

/// What an injection does while it lasts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InjectedFault {
    /// No torque sample arrives.
    TorqueStop,
    /// Samples keep their stamps but repeat the last values before the fault.
    TorqueFreeze,
    /// Joint 3's torque is NaN, joint 6's infinite.
    TorqueNan,
    /// Joint 1's torque is far beyond any sensor's range.
    TorqueRange,
    /// Sample stamps run half a second behind the ones already sent.
    TorqueBackwards,
    /// The camera resends the fault's first frame with fresh stamps.
    CameraFreeze,
    /// No camera frame arrives.
    CameraDrop,
    /// The depth image holds no readings.
    DepthInvalid,
    /// The camera's stamps fall behind the torque's by
    /// [`CLOCK_DRIFT_RATE`] seconds per second.
    ClockDrift,
}

/// How fast the camera's clock falls behind during `clock-drift`: real
/// clocks drift by parts per million and take hours to part; this rate
/// reaches the pairing tolerance in a fraction of a second.
pub const CLOCK_DRIFT_RATE: f64 = 0.5;

/// A torque reading no sensor reports (N·m): beyond `torque.range_nm`'s
/// largest allowed value.
pub const OUT_OF_RANGE_NM: f64 = 1000.0;

impl InjectedFault {
    pub const ALL: [InjectedFault; 9] = [
        InjectedFault::TorqueStop,
        InjectedFault::TorqueFreeze,
        InjectedFault::TorqueNan,
        InjectedFault::TorqueRange,
        InjectedFault::TorqueBackwards,
        InjectedFault::CameraFreeze,
        InjectedFault::CameraDrop,
        InjectedFault::DepthInvalid,
        InjectedFault::ClockDrift,
    ];

    pub fn name(self) -> &'static str {
        match self {
            InjectedFault::TorqueStop => "torque-stop",
            InjectedFault::TorqueFreeze => "torque-freeze",
            InjectedFault::TorqueNan => "torque-nan",
            InjectedFault::TorqueRange => "torque-range",
            InjectedFault::TorqueBackwards => "torque-backwards",
            InjectedFault::CameraFreeze => "camera-freeze",
            InjectedFault::CameraDrop => "camera-drop",
            InjectedFault::DepthInvalid => "depth-invalid",
            InjectedFault::ClockDrift => "clock-drift",
        }
    }

    pub fn is_torque(self) -> bool {
        matches!(
            self,
            InjectedFault::TorqueStop
                | InjectedFault::TorqueFreeze
                | InjectedFault::TorqueNan
                | InjectedFault::TorqueRange
                | InjectedFault::TorqueBackwards
        )
    }

    /// Whether the fault acts on pixels (needs rendered frames).
    pub fn needs_pixels(self) -> bool {
        matches!(self, InjectedFault::CameraFreeze | InjectedFault::DepthInvalid)
    }
}

/// One fault over one span of the controller's clock.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Injection {
    pub fault: InjectedFault,
    pub at_s: f64,
    pub for_s: f64,
}

impl Injection {
    pub fn active(&self, time: Timestamp) -> bool {
        let t = time.as_secs_f64();
        t >= self.at_s && t < self.at_s + self.for_s
    }

    pub fn end_s(&self) -> f64 {
        self.at_s + self.for_s
    }
}

impl std::fmt::Display for Injection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}@{}+{}", self.fault.name(), self.at_s, self.for_s)
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
#[error("--inject {spec:?}: {message}")]
pub struct InjectionError {
    pub spec: String,
    pub message: String,
}

impl FromStr for Injection {
    type Err = InjectionError;

    /// `KIND@AT+FOR`, e.g. `torque-freeze@1.2+1.5` (seconds).
    fn from_str(spec: &str) -> Result<Self, Self::Err> {
        let err = |message: String| InjectionError { spec: spec.to_string(), message };
        let (kind, when) = spec.split_once('@').ok_or_else(|| err("expected KIND@AT+FOR".into()))?;
        let fault = InjectedFault::ALL.into_iter().find(|f| f.name() == kind).ok_or_else(|| {
            let names: Vec<_> = InjectedFault::ALL.iter().map(|f| f.name()).collect();
            err(format!("unknown fault {kind:?}; one of {}", names.join(", ")))
        })?;
        let (at, dur) = when.split_once('+').ok_or_else(|| err("expected KIND@AT+FOR".into()))?;
        let secs = |what: &str, v: &str| match v.parse::<f64>() {
            Ok(x) if (0.0..=86_400.0).contains(&x) => Ok(x),
            _ => Err(err(format!("{what} {v:?} is not a number of seconds in 0..=86400"))),
        };
        let (at_s, for_s) = (secs("start", at)?, secs("duration", dur)?);
        if for_s <= 0.0 {
            return Err(err("the duration must be positive".into()));
        }
        Ok(Injection { fault, at_s, for_s })
    }
}

/// Logs each injection once as it begins and once as it ends.
#[derive(Debug)]
struct Announcer {
    begun: Vec<bool>,
    ended: Vec<bool>,
}

impl Announcer {
    fn new(n: usize) -> Self {
        Announcer { begun: vec![false; n], ended: vec![false; n] }
    }

    fn observe(&mut self, plan: &[Injection], time: Timestamp) {
        for (i, inj) in plan.iter().enumerate() {
            let t = time.as_secs_f64();
            if t >= inj.at_s && !self.begun[i] {
                self.begun[i] = true;
                tracing::warn!("fault injection: {} begins at {time}", inj.fault.name());
            }
            if t >= inj.end_s() && !self.ended[i] {
                self.ended[i] = true;
                tracing::warn!("fault injection: {} ends at {time}", inj.fault.name());
            }
        }
    }
}

/// A torque source with the plan's torque faults applied.
pub struct InjectTorque {
    inner: Box<dyn TorqueSource>,
    plan: Vec<Injection>,
    announce: Announcer,
    /// The last sample sent before a freeze began.
    last_good: Option<[f64; JOINTS]>,
    frozen: Option<[f64; JOINTS]>,
}

impl InjectTorque {
    pub fn new(inner: Box<dyn TorqueSource>, plan: &[Injection]) -> Self {
        let plan: Vec<_> = plan.iter().copied().filter(|i| i.fault.is_torque()).collect();
        InjectTorque { inner, announce: Announcer::new(plan.len()), plan, last_good: None, frozen: None }
    }

    /// The sample as the faulty sensor sends it; `None`: not sent at all.
    fn apply(&mut self, mut s: TorqueSample) -> Option<TorqueSample> {
        self.announce.observe(&self.plan, s.time);
        let active = |f: InjectedFault| self.plan.iter().any(|i| i.fault == f && i.active(s.time));
        if active(InjectedFault::TorqueStop) {
            return None;
        }
        if active(InjectedFault::TorqueFreeze) {
            let held = *self.frozen.get_or_insert(self.last_good.unwrap_or(s.torques_nm));
            s.torques_nm = held;
        } else {
            self.frozen = None;
            self.last_good = Some(s.torques_nm);
        }
        if active(InjectedFault::TorqueNan) {
            s.torques_nm[2] = f64::NAN;
            s.torques_nm[5] = f64::INFINITY;
        }
        if active(InjectedFault::TorqueRange) {
            s.torques_nm[0] = OUT_OF_RANGE_NM;
        }
        if active(InjectedFault::TorqueBackwards) {
            s.time = Timestamp::from_nanos(s.time.as_nanos().saturating_sub(500_000_000));
        }
        Some(s)
    }
}

impl TorqueSource for InjectTorque {
    fn next(&mut self, stop: &AtomicBool) -> Option<TorqueItem> {
        match self.inner.next(stop)? {
            TorqueItem::Sample(s) => Some(self.apply(s).map_or(TorqueItem::Idle, TorqueItem::Sample)),
            other => Some(other),
        }
    }
}

/// What the simulated camera does to one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FramePlan {
    pub drop: bool,
    pub freeze: bool,
    pub depth_invalid: bool,
    /// How far the frame's stamp falls behind its capture time.
    pub stamp_lag: Duration,
}

/// The plan's camera faults, asked once per frame.
#[derive(Debug)]
pub struct CameraInjector {
    plan: Vec<Injection>,
    announce: Announcer,
}

impl CameraInjector {
    pub fn new(plan: &[Injection]) -> Self {
        let plan: Vec<_> = plan.iter().copied().filter(|i| !i.fault.is_torque()).collect();
        CameraInjector { announce: Announcer::new(plan.len()), plan }
    }

    pub fn frame(&mut self, time: Timestamp) -> FramePlan {
        self.announce.observe(&self.plan, time);
        let mut p = FramePlan::default();
        for i in self.plan.iter().filter(|i| i.active(time)) {
            match i.fault {
                InjectedFault::CameraDrop => p.drop = true,
                InjectedFault::CameraFreeze => p.freeze = true,
                InjectedFault::DepthInvalid => p.depth_invalid = true,
                InjectedFault::ClockDrift => {
                    let lag = (time.as_secs_f64() - i.at_s) * CLOCK_DRIFT_RATE;
                    p.stamp_lag = Duration::from_secs_f64(lag.max(0.0));
                }
                _ => {}
            }
        }
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_ones_say_why() {
        let i: Injection = "torque-freeze@1.2+1.5".parse().unwrap();
        assert_eq!(i, Injection { fault: InjectedFault::TorqueFreeze, at_s: 1.2, for_s: 1.5 });
        assert_eq!(i.to_string(), "torque-freeze@1.2+1.5");
        for f in InjectedFault::ALL {
            assert_eq!(format!("{}@0+1", f.name()).parse::<Injection>().unwrap().fault, f);
        }
        let e = "torque-melt@1+1".parse::<Injection>().unwrap_err();
        assert!(
            e.to_string().contains("unknown fault \"torque-melt\"") && e.to_string().contains("clock-drift")
        );
        assert!("torque-stop@1".parse::<Injection>().unwrap_err().message.contains("KIND@AT+FOR"));
        assert!("torque-stop@x+1".parse::<Injection>().unwrap_err().message.contains("start \"x\""));
        assert!("torque-stop@1+0".parse::<Injection>().unwrap_err().message.contains("positive"));
        assert!("torque-stop@1+NaN".parse::<Injection>().is_err());
    }

    /// A source of samples every 25 ms with values that change each time.
    struct Counting(u64);
    impl TorqueSource for Counting {
        fn next(&mut self, _stop: &AtomicBool) -> Option<TorqueItem> {
            self.0 += 1;
            Some(TorqueItem::Sample(TorqueSample {
                time: Timestamp::from_millis(self.0 * 25),
                torques_nm: [self.0 as f64; JOINTS],
                positions_rad: None,
                tool_wrench: None,
            }))
        }
    }

    fn samples(plan: &[Injection], n: usize) -> Vec<TorqueSample> {
        let mut s = InjectTorque::new(Box::new(Counting(0)), plan);
        let stop = AtomicBool::new(false);
        let mut out = Vec::new();
        while out.len() < n {
            match s.next(&stop) {
                Some(TorqueItem::Sample(x)) => out.push(x),
                Some(TorqueItem::Idle) => {}
                other => panic!("{other:?}"),
            }
        }
        out
    }

    #[test]
    fn torque_faults_act_only_inside_their_span() {
        let at = |f, a, d| [Injection { fault: f, at_s: a, for_s: d }];
        // Samples at 25, 50, ... ms; the fault covers [100, 200) ms.
        let stopped = samples(&at(InjectedFault::TorqueStop, 0.1, 0.1), 6);
        let times: Vec<u64> = stopped.iter().map(|s| s.time.as_nanos() / 1_000_000).collect();
        assert_eq!(times, [25, 50, 75, 200, 225, 250]);

        let frozen = samples(&at(InjectedFault::TorqueFreeze, 0.1, 0.1), 10);
        let values: Vec<f64> = frozen.iter().map(|s| s.torques_nm[0]).collect();
        assert_eq!(values, [1.0, 2.0, 3.0, 3.0, 3.0, 3.0, 3.0, 8.0, 9.0, 10.0]);
        assert!(frozen.windows(2).all(|w| w[1].time > w[0].time), "stamps keep advancing");

        let nan = samples(&at(InjectedFault::TorqueNan, 0.09, 0.05), 6);
        assert_eq!(
            nan.iter().map(|s| s.torques_nm[2].is_nan()).collect::<Vec<_>>(),
            [false, false, false, true, true, false]
        );
        assert!(nan[3].torques_nm[5].is_infinite());
        let range = samples(&at(InjectedFault::TorqueRange, 0.09, 0.03), 5);
        assert_eq!(range[3].torques_nm[0], OUT_OF_RANGE_NM);
        assert_eq!(range[4].torques_nm[0], 5.0);
        let back = samples(&at(InjectedFault::TorqueBackwards, 0.09, 0.05), 6);
        assert!(back[3].time < back[2].time);
        assert_eq!(back[5].time, Timestamp::from_millis(150));
    }

    #[test]
    fn camera_faults_plan_each_frame() {
        let plan = [
            Injection { fault: InjectedFault::CameraDrop, at_s: 1.0, for_s: 0.5 },
            Injection { fault: InjectedFault::ClockDrift, at_s: 2.0, for_s: 1.0 },
            Injection { fault: InjectedFault::TorqueStop, at_s: 0.0, for_s: 9.0 },
        ];
        let mut c = CameraInjector::new(&plan);
        assert_eq!(c.frame(Timestamp::from_millis(900)), FramePlan::default(), "torque faults ignored");
        assert!(c.frame(Timestamp::from_millis(1000)).drop);
        assert!(!c.frame(Timestamp::from_millis(1500)).drop);
        let lag = c.frame(Timestamp::from_millis(2400)).stamp_lag;
        assert!((lag.as_secs_f64() - 0.4 * CLOCK_DRIFT_RATE).abs() < 1e-9, "{lag:?}");
        assert_eq!(c.frame(Timestamp::from_millis(3000)).stamp_lag, Duration::ZERO);
    }
}
