// Compile-time stub of the Android SDK class of the same name: only the members the agent
// uses, with the SDK's signatures. Never run, never packaged (android.jar is not available here).
package android.net;
public class LocalSocket implements java.io.Closeable {
    public java.io.InputStream getInputStream() throws java.io.IOException { throw new RuntimeException("Stub!"); }
    public java.io.OutputStream getOutputStream() throws java.io.IOException { throw new RuntimeException("Stub!"); }
    public Credentials getPeerCredentials() throws java.io.IOException { throw new RuntimeException("Stub!"); }
    public void close() throws java.io.IOException { throw new RuntimeException("Stub!"); }
}
