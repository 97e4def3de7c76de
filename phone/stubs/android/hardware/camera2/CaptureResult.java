// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.hardware.camera2;
public class CaptureResult extends CameraMetadata<CaptureResult.Key<?>> {
    public static final class Key<T> {
        private Key() { throw new RuntimeException("Stub!"); }
    }
    public static final Key<Long> SENSOR_TIMESTAMP = null;
    public static final Key<Long> SENSOR_EXPOSURE_TIME = null;
    public static final Key<Integer> SENSOR_SENSITIVITY = null;
    public static final Key<Long> SENSOR_FRAME_DURATION = null;
    public static final Key<Integer> CONTROL_AE_MODE = null;
    CaptureResult() { throw new RuntimeException("Stub!"); }
    public <T> T get(Key<T> key) { throw new RuntimeException("Stub!"); }
    public CaptureRequest getRequest() { throw new RuntimeException("Stub!"); }
}
