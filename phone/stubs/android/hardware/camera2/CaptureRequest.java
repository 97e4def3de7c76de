// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.hardware.camera2;
public final class CaptureRequest extends CameraMetadata<CaptureRequest.Key<?>> {
    public static final class Key<T> {
        private Key() { throw new RuntimeException("Stub!"); }
    }
    public static final Key<Integer> CONTROL_AE_MODE = null;
    public static final Key<Long> SENSOR_EXPOSURE_TIME = null;
    public static final Key<Integer> SENSOR_SENSITIVITY = null;
    public static final Key<Long> SENSOR_FRAME_DURATION = null;
    public Object getTag() { throw new RuntimeException("Stub!"); }
    public static final class Builder {
        private Builder() { throw new RuntimeException("Stub!"); }
        public <T> void set(Key<T> key, T value) { throw new RuntimeException("Stub!"); }
        public void addTarget(android.view.Surface s) { throw new RuntimeException("Stub!"); }
        public void setTag(Object tag) { throw new RuntimeException("Stub!"); }
        public CaptureRequest build() { throw new RuntimeException("Stub!"); }
    }
}
