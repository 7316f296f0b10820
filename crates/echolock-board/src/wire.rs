//! The protocol's frames with this board's settings record and method kind.

use crate::settings::{BoardSettings, MethodKind};

/// A frame to or from this board.
pub type Frame = echolock_protocol::Frame<BoardSettings, MethodKind>;
/// A message to or from this board.
pub type Message = echolock_protocol::Message<BoardSettings, MethodKind>;
/// The answer to a command.
pub type Reply = echolock_protocol::Reply<BoardSettings>;
/// What a command did.
pub type Outcome = echolock_protocol::Outcome<BoardSettings>;
/// The board's telemetry.
pub type Telemetry = echolock_protocol::Telemetry<MethodKind>;
/// A decoder of this board's frames.
pub type FrameDecoder = echolock_protocol::FrameDecoder<BoardSettings, MethodKind>;
