// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.media;
public abstract class Image implements AutoCloseable {
    public abstract int getWidth();
    public abstract int getHeight();
    public abstract long getTimestamp();
    public abstract Plane[] getPlanes();
    public abstract void close();
    public abstract static class Plane {
        public abstract int getRowStride();
        public abstract int getPixelStride();
        public abstract java.nio.ByteBuffer getBuffer();
    }
}
