package org.ati.agent;

import android.content.Context;
import android.graphics.ImageFormat;
import android.hardware.camera2.CameraAccessException;
import android.hardware.camera2.CameraCaptureSession;
import android.hardware.camera2.CameraCharacteristics;
import android.hardware.camera2.CameraDevice;
import android.hardware.camera2.CameraManager;
import android.hardware.camera2.CameraMetadata;
import android.hardware.camera2.CaptureRequest;
import android.hardware.camera2.CaptureResult;
import android.hardware.camera2.TotalCaptureResult;
import android.media.Image;
import android.media.ImageReader;
import android.os.Handler;
import android.os.HandlerThread;
import android.util.Range;

import java.io.IOException;
import java.io.OutputStream;
import java.nio.ByteBuffer;
import java.util.Arrays;
import java.util.HashMap;
import java.util.Map;
import java.util.concurrent.CountDownLatch;
import java.util.concurrent.TimeUnit;

/**
 * The back camera in manual mode: one repeating request (CONTROL_AE_MODE_OFF with
 * SENSOR_EXPOSURE_TIME, SENSOR_SENSITIVITY and SENSOR_FRAME_DURATION) into a YUV_420_888
 * ImageReader. Each image is matched to its CaptureResult by sensor timestamp, so that the frame
 * carries what the sensor applied, not what was asked. Everything runs on one handler thread.
 */
final class CameraSource {
    private final String id;
    private final Range<Long> exposureRange;
    private final Range<Integer> isoRange;
    private final long maxFrameDuration;
    private final int pipelineDepth;
    private final int width, height;
    private final Handler handler;
    private CameraDevice device;
    private CameraCaptureSession session;
    private ImageReader reader;
    private CaptureRequest.Builder builder;
    private volatile OutputStream sink;

    private long exposureNs = 16_666_667L, frameDurationNs = 33_333_333L, controlId;
    private int iso = 100;
    private boolean ae;
    private long frameNumber;
    private final Map<Long, long[]> results = new HashMap<>();
    private final Map<Long, byte[]> waiting = new HashMap<>();

    private CameraSource(String id, CameraCharacteristics ch, int width, int height, Handler handler) {
        this.id = id;
        this.exposureRange = ch.get(CameraCharacteristics.SENSOR_INFO_EXPOSURE_TIME_RANGE);
        this.isoRange = ch.get(CameraCharacteristics.SENSOR_INFO_SENSITIVITY_RANGE);
        Long mfd = ch.get(CameraCharacteristics.SENSOR_INFO_MAX_FRAME_DURATION);
        this.maxFrameDuration = mfd == null ? 0 : mfd;
        Byte depth = ch.get(CameraCharacteristics.REQUEST_PIPELINE_MAX_DEPTH);
        this.pipelineDepth = depth == null ? 0 : depth;
        this.width = width;
        this.height = height;
        this.handler = handler;
    }

    /** CameraManager(Context) is hidden: built by reflection with the shell context. */
    private static CameraManager manager(Context ctx) throws ReflectiveOperationException {
        java.lang.reflect.Constructor<CameraManager> c = CameraManager.class.getDeclaredConstructor(Context.class);
        c.setAccessible(true);
        return c.newInstance(ctx);
    }

    private static boolean manual(CameraCharacteristics ch) {
        int[] caps = ch.get(CameraCharacteristics.REQUEST_AVAILABLE_CAPABILITIES);
        if (caps == null) return false;
        for (int c : caps) {
            if (c == CameraMetadata.REQUEST_AVAILABLE_CAPABILITIES_MANUAL_SENSOR) return true;
        }
        return false;
    }

    static CameraSource open(Context ctx, String wanted, int width, int height) throws Exception {
        CameraManager cm = manager(ctx);
        String id = wanted;
        if (id == null) {
            for (String c : cm.getCameraIdList()) {
                CameraCharacteristics ch = cm.getCameraCharacteristics(c);
                Integer facing = ch.get(CameraCharacteristics.LENS_FACING);
                if (facing != null && facing == CameraMetadata.LENS_FACING_BACK && manual(ch)) {
                    id = c;
                    break;
                }
            }
            if (id == null) throw new IllegalStateException("no back camera with MANUAL_SENSOR among " + Arrays.toString(cm.getCameraIdList()));
        }
        HandlerThread t = new HandlerThread("ati-camera");
        t.start();
        CameraSource src = new CameraSource(id, cm.getCameraCharacteristics(id), width, height, new Handler(t.getLooper()));
        src.start(cm);
        return src;
    }

    private void start(CameraManager cm) throws CameraAccessException, InterruptedException {
        CountDownLatch opened = new CountDownLatch(1);
        cm.openCamera(id, new CameraDevice.StateCallback() {
            @Override
            public void onOpened(CameraDevice d) {
                device = d;
                opened.countDown();
            }

            @Override
            public void onDisconnected(CameraDevice d) {
                Agent.log("camera " + id + " disconnected");
                d.close();
                opened.countDown();
            }

            @Override
            public void onError(CameraDevice d, int error) {
                Agent.log("camera " + id + " error " + error);
                d.close();
                opened.countDown();
            }
        }, handler);
        if (!opened.await(10, TimeUnit.SECONDS) || device == null) throw new IllegalStateException("camera " + id + " did not open");
        reader = ImageReader.newInstance(width, height, ImageFormat.YUV_420_888, 4);
        reader.setOnImageAvailableListener(r -> onImage(), handler);
        CountDownLatch configured = new CountDownLatch(1);
        device.createCaptureSession(Arrays.asList(reader.getSurface()), new CameraCaptureSession.StateCallback() {
            @Override
            public void onConfigured(CameraCaptureSession s) {
                session = s;
                configured.countDown();
            }

            @Override
            public void onConfigureFailed(CameraCaptureSession s) {
                Agent.log("capture session configuration failed");
                configured.countDown();
            }
        }, handler);
        if (!configured.await(10, TimeUnit.SECONDS) || session == null) throw new IllegalStateException("no capture session");
        builder = device.createCaptureRequest(CameraDevice.TEMPLATE_PREVIEW);
        builder.addTarget(reader.getSurface());
        submit();
    }

    String id() {
        return id;
    }

    Wire.Msg describe() {
        return new Wire.Msg().str(1, id).str(2, "back").bool(3, true)
                .u64(4, exposureRange.getLower()).u64(5, exposureRange.getUpper())
                .i32(6, isoRange.getLower()).i32(7, isoRange.getUpper())
                .u64(8, maxFrameDuration).u64(9, pipelineDepth).u64(10, width).u64(11, height);
    }

    void setSink(OutputStream out) {
        sink = out;
    }

    /** Applies a control (negative: keep); returns the exposure and ISO that will be requested. */
    synchronized long[] control(long id, long exposure, int iso, long frameDuration, Boolean ae) {
        if (exposure >= 0) exposureNs = Math.max(exposureRange.getLower(), Math.min(exposureRange.getUpper(), exposure));
        if (iso >= 0) this.iso = Math.max(isoRange.getLower(), Math.min(isoRange.getUpper(), iso));
        if (frameDuration > 0) frameDurationNs = maxFrameDuration > 0 ? Math.min(frameDuration, maxFrameDuration) : frameDuration;
        if (ae != null && ae != this.ae) {
            this.ae = ae;
            Agent.log("control " + id + ": AE " + (ae ? "on" : "off"));
        }
        controlId = id;
        handler.post(this::submit);
        return new long[] {exposureNs, this.iso};
    }

    /** The exposure and ISO the agent requests now. */
    synchronized long[] requested() {
        return new long[] {exposureNs, iso};
    }

    private synchronized void submit() {
        builder.set(CaptureRequest.CONTROL_AE_MODE, ae ? CameraMetadata.CONTROL_AE_MODE_ON : CameraMetadata.CONTROL_AE_MODE_OFF);
        if (!ae) {
            builder.set(CaptureRequest.SENSOR_EXPOSURE_TIME, exposureNs);
            builder.set(CaptureRequest.SENSOR_SENSITIVITY, iso);
            builder.set(CaptureRequest.SENSOR_FRAME_DURATION, Math.max(frameDurationNs, exposureNs));
        }
        builder.setTag(controlId);
        try {
            session.setRepeatingRequest(builder.build(), new CameraCaptureSession.CaptureCallback() {
                @Override
                public void onCaptureCompleted(CameraCaptureSession s, CaptureRequest request, TotalCaptureResult r) {
                    onResult(r);
                }
            }, handler);
        } catch (CameraAccessException e) {
            Agent.log("setRepeatingRequest: " + e.getMessage());
        }
    }

    private static long orZero(Long v) {
        return v == null ? 0 : v;
    }

    private void onResult(TotalCaptureResult r) {
        Long ts = r.get(CaptureResult.SENSOR_TIMESTAMP);
        if (ts == null) return;
        Integer s = r.get(CaptureResult.SENSOR_SENSITIVITY);
        Integer mode = r.get(CaptureResult.CONTROL_AE_MODE);
        Object tag = r.getRequest().getTag();
        long[] applied = {
            orZero(r.get(CaptureResult.SENSOR_EXPOSURE_TIME)), s == null ? 0 : s, orZero(r.get(CaptureResult.SENSOR_FRAME_DURATION)),
            mode != null && mode != CameraMetadata.CONTROL_AE_MODE_OFF ? 1 : 0, tag instanceof Long ? (Long) tag : 0,
        };
        byte[] frame = waiting.remove(ts);
        if (frame != null) emit(ts, frame, applied);
        else results.put(ts, applied);
        if (results.size() > 16) results.clear();
    }

    private void onImage() {
        Image img = reader.acquireLatestImage();
        if (img == null) return;
        long ts = img.getTimestamp();
        byte[] i420 = toI420(img);
        img.close();
        long[] applied = results.remove(ts);
        if (applied != null) emit(ts, i420, applied);
        else waiting.put(ts, i420);
        if (waiting.size() > 4) waiting.clear();
    }

    private byte[] toI420(Image img) {
        int w = img.getWidth(), h = img.getHeight(), cw = (w + 1) / 2, ch = (h + 1) / 2;
        byte[] out = new byte[w * h + 2 * cw * ch];
        Image.Plane[] p = img.getPlanes();
        copy(p[0], w, h, out, 0);
        copy(p[1], cw, ch, out, w * h);
        copy(p[2], cw, ch, out, w * h + cw * ch);
        return out;
    }

    private static void copy(Image.Plane plane, int w, int h, byte[] out, int at) {
        ByteBuffer b = plane.getBuffer();
        int row = plane.getRowStride(), px = plane.getPixelStride();
        for (int y = 0; y < h; y++) {
            for (int x = 0; x < w; x++) {
                out[at + y * w + x] = b.get(y * row + x * px);
            }
        }
    }

    private void emit(long ts, byte[] i420, long[] a) {
        OutputStream out = sink;
        if (out == null) return;
        Wire.Msg applied = new Wire.Msg().u64(1, a[0]).i32(2, (int) a[1]).u64(3, a[2]).bool(4, a[3] != 0).u64(5, a[4]);
        Wire.Msg frame = new Wire.Msg().u64(1, frameNumber++).u64(2, ts).u64(3, width).u64(4, height).u64(5, Wire.I420).bytes(6, i420).msg(7, applied);
        try {
            Wire.send(out, Wire.FRAME, frame);
        } catch (IOException e) {
            sink = null;
        }
    }
}
