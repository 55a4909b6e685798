//! Real-time scheduling, applied by each runtime thread to itself when it
//! starts (`[realtime]` in the configuration): a SCHED_FIFO priority, a CPU
//! set, a pre-faulted stack; and, once per process, mlockall. Each call
//! says why it failed; the runtime warns once and goes on with normal
//! scheduling (a controller that cannot get real-time priority still holds
//! and releases correctly, only with more jitter).

use std::io;

/// Why a real-time setting could not be applied.
#[derive(Debug, thiserror::Error)]
pub enum RealtimeError {
    #[error("SCHED_FIFO priority {priority}: {source}{hint}", hint = hint(source))]
    Priority {
        priority: u8,
        #[source]
        source: io::Error,
    },
    #[error("CPU affinity {cpus:?}: {source}")]
    Affinity {
        cpus: Vec<usize>,
        #[source]
        source: io::Error,
    },
    #[error("mlockall: {source}{hint}", hint = hint(source))]
    LockMemory {
        #[source]
        source: io::Error,
    },
    #[error("CPU wake-up latency {us} us ({CPU_LATENCY_DEVICE}): {source}{hint}", hint = latency_hint(source))]
    CpuLatency {
        us: u32,
        #[source]
        source: io::Error,
    },
}

fn latency_hint(e: &io::Error) -> &'static str {
    match e.kind() {
        io::ErrorKind::PermissionDenied => {
            " (not permitted: the device is root's; the package's udev rule, 60-handover-cpu-latency.rules, \
             gives the handover group write access)"
        }
        _ => "",
    }
}

/// The kernel's PM QoS interface for the CPUs' wake-up latency.
pub const CPU_LATENCY_DEVICE: &str = "/dev/cpu_dma_latency";

/// A PM QoS request on the CPUs' wake-up latency, held for as long as this
/// value lives (the kernel drops the request when its file is closed).
/// With 0 an idle CPU polls instead of halting, so a thread woken on it
/// runs at once rather than after the CPU (or, in a VM, the hypervisor)
/// brings it back from an idle state: the hand-offs on the release path
/// are such wake-ups. The cost is an idle CPU that spins.
#[derive(Debug)]
pub struct CpuLatencyRequest {
    _file: std::fs::File,
}

/// Asks that no CPU take longer than `us` microseconds to wake (cyclictest
/// holds 0 the same way), for as long as the returned request lives.
pub fn hold_cpu_latency(us: u32) -> Result<CpuLatencyRequest, RealtimeError> {
    use std::io::Write;
    let err = |source| RealtimeError::CpuLatency { us, source };
    // The interface takes the value as a native 32-bit integer.
    let value = i32::try_from(us).map_err(|_| err(io::Error::from_raw_os_error(libc::EINVAL)))?;
    let mut file = std::fs::OpenOptions::new().write(true).open(CPU_LATENCY_DEVICE).map_err(err)?;
    file.write_all(&value.to_ne_bytes()).map_err(err)?;
    Ok(CpuLatencyRequest { _file: file })
}

fn hint(e: &io::Error) -> &'static str {
    match e.raw_os_error() {
        Some(libc::EPERM) | Some(libc::ENOMEM) => {
            " (not permitted: grant CAP_SYS_NICE / CAP_IPC_LOCK, or raise LimitRTPRIO / LimitMEMLOCK in the \
             systemd unit, rtprio / memlock in limits.conf)"
        }
        _ => "",
    }
}

/// Puts the calling thread on SCHED_FIFO at `priority` (1..=99), or back on
/// the normal scheduler for 0.
pub fn set_priority(priority: u8) -> Result<(), RealtimeError> {
    let (policy, prio) =
        if priority == 0 { (libc::SCHED_OTHER, 0) } else { (libc::SCHED_FIFO, i32::from(priority)) };
    let param = libc::sched_param { sched_priority: prio };
    // SAFETY: pthread_self() is the calling thread; `param` outlives the call.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), policy, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(RealtimeError::Priority { priority, source: io::Error::from_raw_os_error(rc) })
    }
}

/// The calling thread's (policy, priority), e.g. (`libc::SCHED_FIFO`, 80).
pub fn current_priority() -> (i32, i32) {
    let mut policy = 0;
    let mut param = libc::sched_param { sched_priority: 0 };
    // SAFETY: both pointers are to live locals.
    let rc = unsafe { libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) };
    if rc == 0 {
        (policy, param.sched_priority)
    } else {
        (-1, -1)
    }
}

/// Pins the calling thread to `cpus` (empty: leaves it as it is).
pub fn set_affinity(cpus: &[usize]) -> Result<(), RealtimeError> {
    if cpus.is_empty() {
        return Ok(());
    }
    let err = |source| RealtimeError::Affinity { cpus: cpus.to_vec(), source };
    // SAFETY: cpu_set_t is plain data; CPU_SET is given indices below
    // CPU_SETSIZE (checked); 0 = the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &cpu in cpus {
            if cpu >= libc::CPU_SETSIZE as usize {
                return Err(err(io::Error::from_raw_os_error(libc::EINVAL)));
            }
            libc::CPU_SET(cpu, &mut set);
        }
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(err(io::Error::last_os_error()));
        }
    }
    Ok(())
}

/// The CPUs the calling thread may run on.
pub fn current_affinity() -> Vec<usize> {
    // SAFETY: as in `set_affinity`; CPU_ISSET reads indices below CPU_SETSIZE.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize).filter(|&c| libc::CPU_ISSET(c, &set)).collect()
    }
}

/// mlockall(MCL_CURRENT | MCL_FUTURE): every page the process has and will
/// have stays in RAM, faulted in now rather than on first touch.
pub fn lock_memory() -> Result<(), RealtimeError> {
    // SAFETY: no pointers; affects only this process's paging.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
        Ok(())
    } else {
        Err(RealtimeError::LockMemory { source: io::Error::last_os_error() })
    }
}

/// Touches `kib` KiB of the calling thread's stack, so that its pages are
/// mapped before the first deadline rather than faulted in during one.
pub fn prefault_stack(kib: u32) {
    const CHUNK: usize = 16 * 1024;
    #[inline(never)]
    fn touch(chunks: u32) {
        let mut buf = [0u8; CHUNK];
        std::hint::black_box(&mut buf);
        if chunks > 1 {
            touch(chunks - 1);
        }
    }
    if kib > 0 {
        touch(kib.div_ceil(16));
    }
}

/// Everything `t` asks of the calling thread; the failures, if any.
pub fn enter(t: &crate::config::ThreadScheduling, prefault_kib: u32) -> Vec<RealtimeError> {
    prefault_stack(prefault_kib);
    let mut failed = Vec::new();
    if t.priority > 0 {
        if let Err(e) = set_priority(t.priority) {
            failed.push(e);
        }
    }
    if let Err(e) = set_affinity(&t.cpus) {
        failed.push(e);
    }
    failed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thread_pins_itself_to_one_cpu() {
        let cpus = std::thread::spawn(|| {
            let first = current_affinity()[0];
            set_affinity(&[first]).unwrap();
            (first, current_affinity())
        })
        .join()
        .unwrap();
        assert_eq!(cpus.1, [cpus.0]);
        let beyond = std::thread::spawn(|| set_affinity(&[libc::CPU_SETSIZE as usize])).join().unwrap();
        assert!(matches!(beyond, Err(RealtimeError::Affinity { .. })));
    }

    /// Either the thread gets SCHED_FIFO (privileged, as root or with
    /// CAP_SYS_NICE) and reads it back, or the refusal names its cause.
    #[test]
    fn sched_fifo_is_applied_or_refused_with_the_reason() {
        let (result, now, back) = std::thread::spawn(|| {
            let r = (set_priority(10), current_priority());
            (r.0, r.1, (set_priority(0).is_ok(), current_priority()))
        })
        .join()
        .unwrap();
        match result {
            Ok(()) => assert_eq!(now, (libc::SCHED_FIFO, 10)),
            Err(e) => {
                let text = e.to_string();
                assert!(text.contains("SCHED_FIFO priority 10"), "{text}");
                assert_eq!(now, (libc::SCHED_OTHER, 0), "unchanged after a refusal");
                println!("SCHED_FIFO not permitted here, the refusal checked instead: {text}");
            }
        }
        assert_eq!(back, (true, (libc::SCHED_OTHER, 0)), "back on the normal scheduler");
    }

    #[test]
    fn a_refusal_names_what_to_grant() {
        let e = RealtimeError::Priority { priority: 80, source: io::Error::from_raw_os_error(libc::EPERM) };
        assert!(e.to_string().contains("LimitRTPRIO"), "{e}");
        let e = RealtimeError::LockMemory { source: io::Error::from_raw_os_error(libc::ENOMEM) };
        assert!(e.to_string().contains("LimitMEMLOCK"), "{e}");
    }

    /// The CPUs' wake-up latency the kernel now allows (us): the smallest
    /// held request, or its default (2000 s) when none is held.
    fn current_cpu_latency() -> Option<i32> {
        use std::io::Read;
        let mut buf = [0u8; 4];
        std::fs::File::open(CPU_LATENCY_DEVICE).ok()?.read_exact(&mut buf).ok()?;
        Some(i32::from_ne_bytes(buf))
    }

    /// Either the request is held (as root: the effective latency reads 0
    /// while it lives) or its refusal names the device; a value beyond the
    /// interface's integer is refused before the device is touched.
    #[test]
    fn a_cpu_latency_request_holds_while_it_lives() {
        match hold_cpu_latency(0) {
            Ok(request) => {
                assert_eq!(current_cpu_latency(), Some(0), "held: {request:?}");
                drop(request);
            }
            Err(e) => {
                let text = e.to_string();
                assert!(text.contains(CPU_LATENCY_DEVICE), "{text}");
                println!(
                    "skipped: the PM QoS request is not permitted here, its refusal checked instead: {text}"
                );
            }
        }
        assert!(matches!(hold_cpu_latency(u32::MAX), Err(RealtimeError::CpuLatency { us: u32::MAX, .. })));
        let e = RealtimeError::CpuLatency { us: 0, source: io::Error::from(io::ErrorKind::PermissionDenied) };
        assert!(e.to_string().contains("udev rule"), "{e}");
    }

    #[test]
    fn the_stack_prefault_runs_at_its_limits() {
        std::thread::spawn(|| prefault_stack(1024)).join().unwrap();
        prefault_stack(0);
    }
}
