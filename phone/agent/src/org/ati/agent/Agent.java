package org.ati.agent;

import android.net.LocalServerSocket;
import android.net.LocalSocket;
import android.os.Build;
import android.os.Looper;
import android.os.SystemClock;

import java.io.BufferedOutputStream;
import java.io.DataInputStream;
import java.io.IOException;
import java.io.OutputStream;

/**
 * ATI's camera agent, run on the phone by app_process as the shell user:
 *
 *   CLASSPATH=/data/local/tmp/ati-agent.jar app_process / org.ati.agent.Agent --socket ati-camera
 *
 * It listens on the abstract unix socket NAME (atid reaches it through adb's
 * `localabstract:NAME`), opens the back camera in manual mode through a shell context (as scrcpy
 * does), and streams the bridge protocol: its hello, the accelerometer, gyroscope and light
 * sensor, and every frame's Y/U/V planes with the exposure and ISO its CaptureResult reports.
 * Controls from atid are clamped to the camera's ranges and acknowledged; one with a crop (roi) or
 * HDR, which this agent does not apply, is refused whole. One host at a time.
 * Log lines go to stdout, which atid keeps open through adb's shell.
 */
public final class Agent {
    private static final int SHELL_UID = 2000;
    private static final int ROOT_UID = 0;

    public static void main(String[] args) throws Exception {
        String socket = "ati-camera";
        String cameraId = null;
        int width = 320, height = 240;
        for (int i = 0; i + 1 < args.length; i += 2) {
            switch (args[i]) {
                case "--socket": socket = args[i + 1]; break;
                case "--camera": cameraId = args[i + 1]; break;
                case "--size": {
                    String[] wh = args[i + 1].split("x");
                    width = Integer.parseInt(wh[0]);
                    height = Integer.parseInt(wh[1]);
                    break;
                }
                default: throw new IllegalArgumentException("unknown option " + args[i]);
            }
        }
        Looper.prepareMainLooper();
        CameraSource camera = CameraSource.open(ShellContext.get(), cameraId, width, height);
        Sensors sensors = new Sensors(ShellContext.get());
        LocalServerSocket server = new LocalServerSocket(socket);
        log("ati-agent: " + Build.MODEL + " (Android " + Build.VERSION.RELEASE + "), camera " + camera.id() + ", listening on @" + socket);
        while (true) {
            LocalSocket client = server.accept();
            // An abstract socket has no permissions: any app on the phone could connect. Serve only
            // adbd's streams, which arrive as the shell user (or root under `adb root`).
            int uid = client.getPeerCredentials().getUid();
            if (uid != SHELL_UID && uid != ROOT_UID) {
                log("refused a connection from uid " + uid + " (only adb's shell, uid 2000, or root)");
                client.close();
                continue;
            }
            try {
                session(client, camera, sensors);
                log("session ended");
            } catch (IOException e) {
                log("session ended: " + e.getMessage());
            } finally {
                camera.setSink(null);
                sensors.setSink(null);
                client.close();
            }
        }
    }

    static void log(String line) {
        System.out.println(line);
        System.out.flush();
    }

    private static void session(LocalSocket client, CameraSource camera, Sensors sensors) throws IOException {
        OutputStream out = new BufferedOutputStream(client.getOutputStream(), 1 << 16);
        DataInputStream in = new DataInputStream(client.getInputStream());
        Wire.Msg cam = camera.describe();
        Wire.Msg hello = new Wire.Msg()
                .u64(1, Wire.PROTOCOL).str(2, "agent").str(3, Build.MODEL).str(4, Build.VERSION.RELEASE)
                .msg(5, cam).str(6, camera.id()).u64(7, Wire.MAX_MESSAGE)
                .u64(8, SystemClock.elapsedRealtimeNanos()).str(9, "ati-agent 0.1.0");
        Wire.send(out, Wire.HELLO, hello);
        Wire.Field first = Wire.receive(in, Wire.MAX_MESSAGE);
        if (first == null) return;
        if (first.number != Wire.HELLO) throw new IOException("expected hello first, got field " + first.number);
        long protocol = 0;
        Wire.Reader r = new Wire.Reader(first.bytes);
        for (Wire.Field f; (f = r.next()) != null; ) {
            if (f.number == 1) protocol = f.varint;
        }
        if (protocol != Wire.PROTOCOL) {
            String why = "protocol version " + protocol + " from the host, this side speaks " + Wire.PROTOCOL;
            Wire.send(out, Wire.GOODBYE, new Wire.Msg().str(1, why));
            throw new IOException(why);
        }
        camera.setSink(out);
        sensors.setSink(out);
        for (Wire.Field body; (body = Wire.receive(in, Wire.MAX_MESSAGE)) != null; ) {
            if (body.number == Wire.GOODBYE) return;
            if (body.number != Wire.CONTROL) throw new IOException("unexpected field " + body.number + " from the host");
            long id = 0, exposure = -1, frameDuration = -1;
            int iso = -1;
            Boolean ae = null;
            String unsupported = null;
            Wire.Reader c = new Wire.Reader(body.bytes);
            for (Wire.Field f; (f = c.next()) != null; ) {
                switch (f.number) {
                    case 1: id = f.varint; break;
                    case 2: exposure = f.varint; break;
                    case 3: iso = (int) f.varint; break;
                    case 4: frameDuration = f.varint; break;
                    case 5: unsupported = "roi"; break;
                    case 6: unsupported = "hdr"; break;
                    case 7: ae = f.varint != 0; break;
                    default: break;
                }
            }
            if (unsupported != null) {
                // A control lands whole or not at all: nothing of one this agent cannot apply.
                long[] kept = camera.requested();
                String why = unsupported + " is not applied by this agent; nothing of control " + id + " was applied";
                Wire.send(out, Wire.ACK, new Wire.Msg().u64(1, id).bool(2, false).str(3, why).u64(4, kept[0]).i32(5, (int) kept[1]));
                continue;
            }
            long[] applied = camera.control(id, exposure, iso, frameDuration, ae);
            Wire.send(out, Wire.ACK, new Wire.Msg().u64(1, id).bool(2, true).u64(4, applied[0]).i32(5, (int) applied[1]));
        }
    }

    private Agent() {}
}
