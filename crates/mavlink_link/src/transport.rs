//! Byte transports: UDP (in/out) and serial.

use std::io::{self, Read, Write};
use std::net::{Ipv4Addr, Ipv6Addr, SocketAddr, UdpSocket};
use std::sync::Mutex;
use std::time::Duration;

use crate::config::Endpoint;
use crate::error::LinkError;
use crate::lock;

/// How long a blocking read waits, so that threads notice a stop request.
pub(crate) const READ_TIMEOUT: Duration = Duration::from_millis(50);

pub(crate) enum Transport {
    Udp {
        socket: UdpSocket,
        /// `udpout`: always send here. `udpin`: None, answer the learnt peer.
        fixed_peer: Option<SocketAddr>,
        peer: Mutex<Option<SocketAddr>>,
    },
    Serial {
        reader: Mutex<Box<dyn serialport::SerialPort>>,
        writer: Mutex<Box<dyn serialport::SerialPort>>,
    },
}

impl std::fmt::Debug for Transport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Transport::Udp {
                socket, fixed_peer, ..
            } => f
                .debug_struct("Udp")
                .field("local", &socket.local_addr().ok())
                .field("fixed_peer", fixed_peer)
                .finish_non_exhaustive(),
            Transport::Serial { .. } => f.debug_struct("Serial").finish_non_exhaustive(),
        }
    }
}

/// What a receive call got.
pub(crate) enum Received {
    /// `n` bytes, from this address (UDP).
    Bytes(usize, Option<SocketAddr>),
    /// Nothing within [`READ_TIMEOUT`].
    Timeout,
}

impl Transport {
    pub(crate) fn open(url: &str, endpoint: &Endpoint) -> Result<Self, LinkError> {
        match endpoint {
            Endpoint::UdpIn(addr) => Ok(Transport::Udp {
                socket: bind(url, *addr)?,
                fixed_peer: None,
                peer: Mutex::new(None),
            }),
            Endpoint::UdpOut(target) => {
                let any: SocketAddr = if target.is_ipv4() {
                    (Ipv4Addr::UNSPECIFIED, 0).into()
                } else {
                    (Ipv6Addr::UNSPECIFIED, 0).into()
                };
                Ok(Transport::Udp {
                    socket: bind(url, any)?,
                    fixed_peer: Some(*target),
                    peer: Mutex::new(Some(*target)),
                })
            }
            Endpoint::Serial { device, baud } => {
                let serial_err = |e: serialport::Error| LinkError::Serial {
                    url: url.to_string(),
                    device: device.clone(),
                    baud: *baud,
                    reason: e.to_string(),
                };
                // 8N1 without flow control, as mavlink's direct-serial transport opens ports.
                let reader = serialport::new(device, *baud)
                    .data_bits(serialport::DataBits::Eight)
                    .parity(serialport::Parity::None)
                    .stop_bits(serialport::StopBits::One)
                    .flow_control(serialport::FlowControl::None)
                    .timeout(READ_TIMEOUT)
                    .open()
                    .map_err(serial_err)?;
                let writer = reader.try_clone().map_err(serial_err)?;
                Ok(Transport::Serial {
                    reader: Mutex::new(reader),
                    writer: Mutex::new(writer),
                })
            }
        }
    }

    /// Whether bytes come as a stream (frames may span reads).
    pub(crate) fn is_stream(&self) -> bool {
        matches!(self, Transport::Serial { .. })
    }

    pub(crate) fn local_addr(&self) -> Option<SocketAddr> {
        match self {
            Transport::Udp { socket, .. } => socket.local_addr().ok(),
            Transport::Serial { .. } => None,
        }
    }

    /// `udpin`: answer `addr` from now on.
    pub(crate) fn set_peer(&self, addr: SocketAddr) {
        if let Transport::Udp {
            fixed_peer: None,
            peer,
            ..
        } = self
        {
            *lock(peer) = Some(addr);
        }
    }

    /// Where UDP frames go (None for `udpin` before a peer was heard, and for serial).
    pub(crate) fn peer(&self) -> Option<SocketAddr> {
        match self {
            Transport::Udp { peer, .. } => *lock(peer),
            Transport::Serial { .. } => None,
        }
    }

    /// Sends one frame; Ok(false) when there is nobody to send to yet.
    pub(crate) fn send(&self, frame: &[u8]) -> io::Result<bool> {
        match self {
            Transport::Udp { socket, peer, .. } => {
                let Some(to) = *lock(peer) else {
                    return Ok(false);
                };
                socket.send_to(frame, to).map(|_| true)
            }
            Transport::Serial { writer, .. } => {
                let mut w = lock(writer);
                w.write_all(frame)?;
                Ok(true)
            }
        }
    }

    pub(crate) fn recv(&self, buf: &mut [u8]) -> io::Result<Received> {
        let timed_out = |e: &io::Error| {
            matches!(
                e.kind(),
                io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
            )
        };
        match self {
            Transport::Udp { socket, .. } => match socket.recv_from(buf) {
                Ok((n, from)) => Ok(Received::Bytes(n, Some(from))),
                Err(e) if timed_out(&e) => Ok(Received::Timeout),
                Err(e) => Err(e),
            },
            Transport::Serial { reader, .. } => match lock(reader).read(buf) {
                Ok(0) => Ok(Received::Timeout),
                Ok(n) => Ok(Received::Bytes(n, None)),
                Err(e) if timed_out(&e) => Ok(Received::Timeout),
                Err(e) => Err(e),
            },
        }
    }
}

fn bind(url: &str, addr: SocketAddr) -> Result<UdpSocket, LinkError> {
    let bind_err = |source| LinkError::Bind {
        url: url.to_string(),
        addr,
        source,
    };
    let socket = UdpSocket::bind(addr).map_err(bind_err)?;
    socket
        .set_read_timeout(Some(READ_TIMEOUT))
        .map_err(bind_err)?;
    Ok(socket)
}
