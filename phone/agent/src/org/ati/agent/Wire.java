package org.ati.agent;

import java.io.ByteArrayOutputStream;
import java.io.DataInputStream;
import java.io.IOException;
import java.io.OutputStream;

/**
 * The bridge's wire format (proto/ati/bridge/v1/bridge.proto) by hand: protobuf encoding of the
 * few messages the agent sends and receives, framed by a 4-byte big-endian length. Hand-written
 * so that the agent needs no library on the phone; field numbers follow bridge.proto.
 */
final class Wire {
    static final int PROTOCOL = 1;
    static final int MAX_MESSAGE = 4 << 20;

    // Message.body field numbers.
    static final int HELLO = 1, SENSOR = 2, FRAME = 3, CONTROL = 4, ACK = 5, GOODBYE = 6;
    // SensorSample.Kind and Frame.Format.
    static final int ACCELEROMETER = 1, GYROSCOPE = 2, LIGHT = 3;
    static final int Y8 = 1, I420 = 2;

    /** A protobuf message under construction. */
    static final class Msg {
        private final ByteArrayOutputStream b = new ByteArrayOutputStream();

        private void varint(long v) {
            while ((v & ~0x7FL) != 0) {
                b.write((int) ((v & 0x7F) | 0x80));
                v >>>= 7;
            }
            b.write((int) v);
        }

        private void tag(int field, int type) {
            varint(((long) field << 3) | type);
        }

        Msg u64(int field, long v) {
            if (v != 0) {
                tag(field, 0);
                varint(v);
            }
            return this;
        }

        Msg i32(int field, int v) {
            return u64(field, v); // negative int32 is sign-extended to 10 bytes, as protobuf does
        }

        Msg bool(int field, boolean v) {
            return u64(field, v ? 1 : 0);
        }

        Msg bytes(int field, byte[] v) {
            if (v.length != 0) {
                tag(field, 2);
                varint(v.length);
                b.write(v, 0, v.length);
            }
            return this;
        }

        Msg str(int field, String v) {
            return bytes(field, v.getBytes(java.nio.charset.StandardCharsets.UTF_8));
        }

        Msg msg(int field, Msg m) {
            byte[] v = m.toBytes();
            tag(field, 2);
            varint(v.length);
            b.write(v, 0, v.length);
            return this;
        }

        Msg floats(int field, float[] v) {
            if (v.length != 0) {
                tag(field, 2);
                varint(4L * v.length);
                for (float f : v) {
                    int bits = Float.floatToIntBits(f);
                    for (int k = 0; k < 4; k++) {
                        b.write((bits >>> (8 * k)) & 0xFF);
                    }
                }
            }
            return this;
        }

        byte[] toBytes() {
            return b.toByteArray();
        }
    }

    /** Writes Message{body = m in field `body`}, framed. */
    static void send(OutputStream out, int body, Msg m) throws IOException {
        byte[] inner = new Msg().msg(body, m).toBytes();
        int n = inner.length;
        byte[] frame = new byte[4 + n];
        frame[0] = (byte) (n >>> 24);
        frame[1] = (byte) (n >>> 16);
        frame[2] = (byte) (n >>> 8);
        frame[3] = (byte) n;
        System.arraycopy(inner, 0, frame, 4, n);
        synchronized (out) {
            out.write(frame);
            out.flush();
        }
    }

    /** One decoded field of a message: number, wire type and value. */
    static final class Field {
        int number;
        int type;
        long varint;
        byte[] bytes;
        int fixed32;
    }

    /** Iterates over the fields of an encoded message. */
    static final class Reader {
        private final byte[] b;
        private int pos;

        Reader(byte[] b) {
            this.b = b;
        }

        private long varint() throws IOException {
            long v = 0;
            for (int shift = 0; shift < 64; shift += 7) {
                if (pos >= b.length) throw new IOException("truncated varint");
                int x = b[pos++] & 0xFF;
                v |= (long) (x & 0x7F) << shift;
                if ((x & 0x80) == 0) return v;
            }
            throw new IOException("varint over 10 bytes");
        }

        /** The next field, or null at the end. */
        Field next() throws IOException {
            if (pos >= b.length) return null;
            Field f = new Field();
            long key = varint();
            f.number = (int) (key >>> 3);
            f.type = (int) (key & 7);
            switch (f.type) {
                case 0:
                    f.varint = varint();
                    break;
                case 1:
                    if (pos + 8 > b.length) throw new IOException("truncated fixed64");
                    pos += 8;
                    break;
                case 2: {
                    long n = varint();
                    if (n < 0 || pos + n > b.length) throw new IOException("length " + n + " past the end");
                    f.bytes = java.util.Arrays.copyOfRange(b, pos, pos + (int) n);
                    pos += (int) n;
                    break;
                }
                case 5:
                    if (pos + 4 > b.length) throw new IOException("truncated fixed32");
                    f.fixed32 = (b[pos] & 0xFF) | (b[pos + 1] & 0xFF) << 8 | (b[pos + 2] & 0xFF) << 16 | (b[pos + 3] & 0xFF) << 24;
                    pos += 4;
                    break;
                default:
                    throw new IOException("wire type " + f.type);
            }
            return f;
        }
    }

    /** Reads one framed Message; returns its body field (number and bytes), or null at end of stream. */
    static Field receive(DataInputStream in, int limit) throws IOException {
        int n;
        try {
            n = in.readInt();
        } catch (java.io.EOFException e) {
            return null;
        }
        if (n < 0 || n > limit) throw new IOException("message of " + (n & 0xFFFFFFFFL) + " bytes is over the limit of " + limit);
        byte[] m = new byte[n];
        in.readFully(m);
        Field body = new Reader(m).next();
        if (body == null || body.type != 2) throw new IOException("an empty message (no body)");
        return body;
    }

    private Wire() {}
}
