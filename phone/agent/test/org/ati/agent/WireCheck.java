package org.ati.agent;

import java.io.BufferedOutputStream;
import java.io.DataInputStream;
import java.io.OutputStream;

/**
 * Runs the agent's hand-written protobuf on a JVM, for the Rust side to check against prost:
 * `encode` writes a hello, a sensor sample, a frame and an ack to stdout; `decode` reads framed
 * controls from stdin and prints each one's fields.
 */
public final class WireCheck {
    public static void main(String[] args) throws Exception {
        if (args.length > 0 && args[0].equals("decode")) {
            DataInputStream in = new DataInputStream(System.in);
            for (Wire.Field body; (body = Wire.receive(in, Wire.MAX_MESSAGE)) != null; ) {
                StringBuilder s = new StringBuilder("body " + body.number);
                Wire.Reader r = new Wire.Reader(body.bytes);
                for (Wire.Field f; (f = r.next()) != null; ) {
                    s.append(' ').append(f.number).append('=').append(f.type == 5 ? Float.toString(Float.intBitsToFloat(f.fixed32)) : Long.toString(f.varint));
                }
                System.out.println(s);
            }
            return;
        }
        OutputStream out = new BufferedOutputStream(System.out);
        Wire.Msg cam = new Wire.Msg().str(1, "0").str(2, "back").bool(3, true).u64(4, 13_000).u64(5, 100_000_000L)
                .i32(6, 50).i32(7, 3200).u64(8, 250_000_000L).u64(9, 8).u64(10, 320).u64(11, 240);
        Wire.send(out, Wire.HELLO, new Wire.Msg().u64(1, Wire.PROTOCOL).str(2, "agent").str(3, "SM-S931B").str(4, "15")
                .msg(5, cam).str(6, "0").u64(7, Wire.MAX_MESSAGE).u64(8, 123_456_789L).str(9, "ati-agent 0.1.0"));
        Wire.send(out, Wire.SENSOR, new Wire.Msg().u64(1, Wire.GYROSCOPE).u64(2, 42L).floats(3, new float[] {0.5f, -1.25f, 3.0f}));
        Wire.Msg applied = new Wire.Msg().u64(1, 8_000_000L).i32(2, 400).u64(3, 33_333_333L).bool(4, false).u64(5, 7);
        Wire.send(out, Wire.FRAME, new Wire.Msg().u64(1, 99).u64(2, 1_000_000_000_000L).u64(3, 2).u64(4, 2).u64(5, Wire.I420)
                .bytes(6, new byte[] {1, 2, 3, 4, 5, 6}).msg(7, applied));
        Wire.send(out, Wire.ACK, new Wire.Msg().u64(1, 7).bool(2, true).u64(4, 8_000_000L).i32(5, -1));
        out.flush();
    }

    private WireCheck() {}
}
