// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.media;
public class ImageReader implements AutoCloseable {
    public static ImageReader newInstance(int width, int height, int format, int maxImages) { throw new RuntimeException("Stub!"); }
    public android.view.Surface getSurface() { throw new RuntimeException("Stub!"); }
    public Image acquireLatestImage() { throw new RuntimeException("Stub!"); }
    public void setOnImageAvailableListener(OnImageAvailableListener l, android.os.Handler h) { throw new RuntimeException("Stub!"); }
    public void close() { throw new RuntimeException("Stub!"); }
    public interface OnImageAvailableListener {
        void onImageAvailable(ImageReader reader);
    }
}
