//! The codec every `seeswitch.v1` service and client uses: prost's, except that a message
//! that does not decode is the sender's mistake, so it is `INVALID_ARGUMENT` with a message a
//! person can act on, not prost's `INTERNAL` (tonic-prost maps decode errors to INTERNAL).

use std::marker::PhantomData;

use prost::Message;
use tonic::codec::{BufferSettings, Codec, DecodeBuf, Decoder};
use tonic::Status;
use tonic_prost::ProstEncoder;

/// Prost encoding; decode failures are `INVALID_ARGUMENT`.
#[derive(Debug, Clone)]
pub struct CheckedCodec<T, U> {
    _pd: PhantomData<(T, U)>,
}

impl<T, U> Default for CheckedCodec<T, U> {
    fn default() -> Self {
        CheckedCodec { _pd: PhantomData }
    }
}

impl<T, U> Codec for CheckedCodec<T, U>
where
    T: Message + Send + 'static,
    U: Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = ProstEncoder<T>;
    type Decoder = CheckedDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        ProstEncoder::new(BufferSettings::default())
    }

    fn decoder(&mut self) -> Self::Decoder {
        CheckedDecoder { _pd: PhantomData }
    }
}

/// Decodes `U`; a malformed message is `INVALID_ARGUMENT`.
#[derive(Debug, Clone)]
pub struct CheckedDecoder<U> {
    _pd: PhantomData<U>,
}

impl<U: Message + Default> Decoder for CheckedDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        decode(buf).map(Some)
    }
}

/// `U` from `bytes`, or the status a malformed message gets (also for fuzzing).
pub fn decode<U: Message + Default>(bytes: impl prost::bytes::Buf) -> Result<U, Status> {
    U::decode(bytes).map_err(|e| {
        Status::invalid_argument(format!(
            "the message is not a valid {} ({e}): send one encoded from the server's .proto files \
             (grpcurl describe lists them)",
            std::any::type_name::<U>()
                .rsplit("::")
                .next()
                .unwrap_or("message")
        ))
    })
}
