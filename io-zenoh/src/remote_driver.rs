//! A remote driver's command stream as the plant must see it: the newest command holds for
//! [`COMMAND_TIMEOUT_NS`] after it arrived; then the link is lost and the torques fade linearly
//! to zero over [`FADE_NS`], as the CAN link does on link-lost (io-can's bridge), so that a
//! peer that stops (crashed, network gone) never leaves a torque on the handwheel.

use crate::codec::{DriverCommandV1, RemoteDriverState};
use rt_core::bus::DriverCommand;

/// How long a remote command holds, ns: 100 ms, twice the CAN link's 50 ms because a remote
/// network (Wi-Fi, a VPN) has more jitter than a CAN bus; a peer that sends at 20 Hz or faster
/// never times out on localhost or a LAN.
pub const COMMAND_TIMEOUT_NS: u64 = 100_000_000;
/// Fade time after a timeout, ns: 100 ms, the CAN link's default.
pub const FADE_NS: u64 = 100_000_000;

/// The remote driver's state machine.
#[derive(Debug, Clone, Default)]
pub struct RemoteDriver {
    last: Option<(DriverCommandV1, u64)>,
    lost: bool,
    link_lost_events: u64,
    alive: u8,
}

impl RemoteDriver {
    /// A command arrived at `now_ns` (CLOCK_MONOTONIC).
    pub fn on_command(&mut self, cmd: DriverCommandV1, now_ns: u64) {
        self.last = Some((cmd, now_ns));
        self.lost = false;
        self.alive = self.alive.wrapping_add(1);
    }

    /// Where the stream stands at `now_ns`; counts a link-lost event on the first look after a
    /// timeout.
    pub fn state(&mut self, now_ns: u64) -> RemoteDriverState {
        match self.last {
            None => RemoteDriverState::Waiting,
            Some((_, t)) if now_ns.saturating_sub(t) > COMMAND_TIMEOUT_NS => {
                if !self.lost {
                    self.lost = true;
                    self.link_lost_events += 1;
                }
                RemoteDriverState::Lost
            }
            Some(_) => RemoteDriverState::Active,
        }
    }

    /// The bus command the plant should use at `now_ns`.
    pub fn command(&mut self, now_ns: u64) -> DriverCommand {
        let state = self.state(now_ns);
        let Some((cmd, t)) = self.last else {
            // Nothing yet: zero torque, link lost (the plant's DRIVER_STALE stays off because
            // the gateway is alive and writing).
            return DriverCommand {
                link_lost: 1,
                road_friction: 1.0,
                ..DriverCommand::default()
            };
        };
        let scale = match state {
            RemoteDriverState::Lost => {
                let into_fade = now_ns.saturating_sub(t + COMMAND_TIMEOUT_NS);
                1.0 - (into_fade as f64 / FADE_NS as f64).min(1.0)
            }
            _ => 1.0,
        };
        cmd.to_bus(scale, t, state == RemoteDriverState::Lost, self.alive)
    }

    /// Timeouts so far.
    pub fn link_lost_events(&self) -> u64 {
        self.link_lost_events
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn torque(nm: f64) -> DriverCommandV1 {
        DriverCommandV1 {
            steering_torque_nm: nm,
            external_request_nm: Some(2.0),
            external_enable: Some(true),
            vehicle_speed_m_s: None,
            road_friction: None,
        }
    }

    #[test]
    fn nothing_received_is_zero_torque_with_the_link_lost() {
        let mut d = RemoteDriver::default();
        let c = d.command(5 * MS);
        assert_eq!(
            (c.steering_torque, c.link_lost, c.road_friction),
            (0.0, 1, 1.0)
        );
        assert_eq!(d.state(5 * MS), RemoteDriverState::Waiting);
        assert_eq!(d.link_lost_events(), 0);
    }

    #[test]
    fn a_command_holds_for_the_timeout_then_fades_to_zero_and_stays_there() {
        let mut d = RemoteDriver::default();
        let t0 = 1000 * MS;
        d.on_command(torque(4.0), t0);
        for dt in [0, 50 * MS, COMMAND_TIMEOUT_NS] {
            let c = d.command(t0 + dt);
            assert_eq!(
                (c.steering_torque, c.link_lost, c.external_enable),
                (4.0, 0, 1)
            );
            assert_eq!(c.rx_time_ns, t0);
        }
        // Half-way through the fade: half the torque, link lost, external request off.
        let c = d.command(t0 + COMMAND_TIMEOUT_NS + FADE_NS / 2);
        assert!(
            (c.steering_torque - 2.0).abs() < 1e-12,
            "{}",
            c.steering_torque
        );
        assert_eq!((c.link_lost, c.external_enable), (1, 0));
        for dt in [FADE_NS, 10 * FADE_NS, 1_000_000 * MS] {
            assert_eq!(d.command(t0 + COMMAND_TIMEOUT_NS + dt).steering_torque, 0.0);
        }
        assert_eq!(d.state(t0 + 10_000 * MS), RemoteDriverState::Lost);
        assert_eq!(d.link_lost_events(), 1, "one stop is one event");
        // The stream comes back: the new torque at once.
        d.on_command(torque(-1.0), t0 + 20_000 * MS);
        let c = d.command(t0 + 20_000 * MS);
        assert_eq!((c.steering_torque, c.link_lost), (-1.0, 0));
        assert_eq!(d.state(t0 + 20_000 * MS), RemoteDriverState::Active);
    }

    #[test]
    fn the_alive_counter_counts_commands_and_wraps() {
        let mut d = RemoteDriver::default();
        for k in 0..300u64 {
            d.on_command(torque(0.0), k * MS);
        }
        assert_eq!(d.command(300 * MS).alive, (300 % 256) as u8);
    }
}
